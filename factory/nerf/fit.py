"""Fit a scene's NeRF: Adam on random ray batches drawn across all training images.

Every `heldout_every`-th image (index 0, k, 2k, ...) is held out and only used for PSNR. The
number of rays per step adapts so that about `samples_per_batch` samples are evaluated (few
rays while the occupancy grid is still full, more once empty space is skipped). Writes
``SCENE/nerf/model.pt`` and ``SCENE/fit.json`` (preset, steps done (fewer than fit.steps when
fit.max_seconds ran out first), seconds, psnr_curve rows
{step, seconds, train_psnr, heldout_psnr|null}, heldout_psnr, ...). `seconds` counts fitting
only, not the held-out evaluations.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from factory.errors import FactoryError
from factory.nerf.config import NerfConfig
from factory.nerf.model import NerfModel, save_checkpoint
from factory.nerf.render import distortion_loss, pixel_rays, render_image, render_rays
from factory.scene import Scene


def split_views(n: int, every: int) -> tuple[list[int], list[int]]:
    """(train, held-out) indices: every `every`-th image from 0 is held out (none if every=0)."""
    held = [i for i in range(n) if every and i % every == 0] if n > 2 else []
    return [i for i in range(n) if i not in held], held


def psnr(mse: float) -> float:
    return -10 * math.log10(max(mse, 1e-12))


class RayBatches:
    """Training images as one padded uint8 tensor; draws random pixels across them."""

    def __init__(self, scene: Scene, ids: list[int], device):
        imgs = [scene.load_image(i) for i in ids]
        hm, wm = max(im.shape[0] for im in imgs), max(im.shape[1] for im in imgs)
        pix = np.zeros((len(imgs), hm, wm, 3), np.uint8)
        for k, im in enumerate(imgs):
            pix[k, :im.shape[0], :im.shape[1]] = im
        self.pixels = torch.from_numpy(pix).to(device)                       # [N,Hm,Wm,3]
        self.size = torch.tensor([im.shape[:2] for im in imgs], device=device)  # [N,2] (H, W)
        self.K = torch.tensor(np.stack([scene.frames[i].K for i in ids]), dtype=torch.float32, device=device)
        self.pose = torch.tensor(np.stack([scene.frames[i].cam_from_world for i in ids]),
                                 dtype=torch.float32, device=device)

    def sample(self, n: int, generator: torch.Generator, jitter: bool = True):
        """n random training pixels -> (origins [n,3], dirs [n,3], rgb [n,3] in [0,1]). With
        `jitter` each ray passes through a uniform random point of its pixel instead of its
        centre, so the field is fitted to the pixel's footprint (what a camera pixel, and the
        synthetic box filter, integrate) rather than to one point of it."""
        dev = self.pixels.device
        img = torch.randint(len(self.pixels), (n,), device=dev, generator=generator)
        hw = self.size[img]
        v = (torch.rand(n, device=dev, generator=generator) * hw[:, 0]).long().clamp_max(hw[:, 0] - 1)
        u = (torch.rand(n, device=dev, generator=generator) * hw[:, 1]).long().clamp_max(hw[:, 1] - 1)
        du, dv = (torch.rand(2, n, device=dev, generator=generator) if jitter
                  else torch.full((2, n), 0.5, device=dev))
        o, d = pixel_rays(self.K[img], self.pose[img], u.float() + du, v.float() + dv)
        return o, d, self.pixels[img, v, u].float() / 255


def heldout_psnr(model: NerfModel, scene: Scene, ids: list[int]) -> float | None:
    """Mean-squared error over all pixels of the held-out views, as PSNR (dB)."""
    if not ids:
        return None
    dev = next(model.parameters()).device
    err, count = 0.0, 0
    model.eval()
    for i in ids:
        f = scene.frames[i]
        out = render_image(model, torch.tensor(f.K, dtype=torch.float32, device=dev),
                           torch.tensor(f.cam_from_world, dtype=torch.float32, device=dev),
                           f.height, f.width, scene.near, scene.far)
        gt = torch.from_numpy(scene.load_image(i)).to(dev).float() / 255
        err += float(((out["rgb"] - gt) ** 2).sum())
        count += gt.numel()
    model.train()
    return psnr(err / count)


def fit_scene(scene_root: str | Path, config: NerfConfig, progress: bool = True, device: str = "cpu") -> dict:
    """Fit the NeRF of the scene at `scene_root`; writes the checkpoint and fit.json -> the
    fit.json content."""
    from tqdm import tqdm
    scene = Scene.load(scene_root)
    fc = config.fit
    train_ids, held_ids = split_views(len(scene.frames), fc.heldout_every)
    if fc.tv > 0 and config.encoder.kind != "tensorf":
        raise FactoryError(f"fit.tv={fc.tv}: total variation is defined for encoder.kind=tensorf only; set fit.tv=0")
    if len(train_ids) < 2:
        raise FactoryError(f"{scene_root}: {len(scene.frames)} images; a NeRF needs at least 3")
    torch.manual_seed(fc.seed)
    gen = torch.Generator(device=device).manual_seed(fc.seed)
    model = NerfModel(config, scene.near, scene.far).to(device)
    data = RayBatches(scene, train_ids, device)
    opt = torch.optim.Adam([{"params": model.field.encoder.parameters(), "lr": fc.lr},
                            {"params": model.field.mlp_parameters(), "lr": fc.mlp_lr}], betas=(0.9, 0.99), eps=1e-15)
    base_lrs = [g["lr"] for g in opt.param_groups]
    rays = fc.batch_rays
    curve, seconds, occupied = [], 0.0, 1.0
    bar = tqdm(range(1, fc.steps + 1), desc=f"fit {scene.name}", unit="step", disable=not progress)
    for step in bar:
        t0 = time.perf_counter()
        spent = max(step / fc.steps, seconds / fc.max_seconds if fc.max_seconds > 0 else 0.0)  # budget used
        decay = fc.lr_decay ** min(spent, 1.0)
        for g, lr in zip(opt.param_groups, base_lrs):
            g["lr"] = lr * decay
        o, d, target = data.sample(rays, gen, fc.pixel_jitter)
        out = render_rays(model, o, d, scene.near, scene.far, perturb=True, generator=gen)
        mse = F.mse_loss(out["rgb"], target)
        loss = mse if fc.loss == "l2" else F.huber_loss(out["rgb"], target, delta=fc.huber_delta)
        if fc.distortion > 0 and spent > fc.distortion_from:
            loss = loss + fc.distortion * distortion_loss(out["weights"], out["u"])
        if fc.tv > 0:
            loss = loss + fc.tv * model.field.encoder.total_variation()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        oc = config.occupancy
        if oc.enabled and step >= oc.warmup_steps and step % oc.update_every == 0:
            occupied = model.update_grid(gen)
        rays = int(min(fc.max_batch_rays, max(256, rays * fc.samples_per_batch / max(out["evaluated"], 1))))
        seconds += time.perf_counter() - t0
        train_psnr = psnr(mse.item())
        done = step == fc.steps or 0 < fc.max_seconds <= seconds
        if step % fc.log_every == 0 or done:
            held = heldout_psnr(model, scene, held_ids) if fc.eval_every and step % fc.eval_every == 0 else None
            curve.append({"step": step, "seconds": round(seconds, 3), "train_psnr": round(train_psnr, 3),
                          "heldout_psnr": None if held is None else round(held, 3)})
        bar.set_postfix(loss=f"{loss.item():.4f}", psnr=f"{train_psnr:.2f}", rays=rays, occ=f"{occupied:.2f}")
        if done:
            break
    bar.close()
    if config.occupancy.enabled:
        occupied = model.refresh_grid()
    final = heldout_psnr(model, scene, held_ids)
    save_checkpoint(model, scene.root, step)
    report = {"preset": config.preset, "steps": step, "seconds": round(seconds, 3),
              "psnr_curve": curve, "heldout_psnr": None if final is None else round(final, 3),
              "heldout_views": held_ids, "train_views": len(train_ids), "occupied_fraction": round(occupied, 4),
              "device": str(device), "config": dataclasses.asdict(config)}
    (scene.root / "fit.json").write_text(json.dumps(report, indent=1))
    return report
