"""Fit a scene's NeRF: Adam on random ray batches drawn across all training images.

Every `heldout_every`-th image (index 0, k, 2k, ...) is held out and only used for PSNR. The
number of rays per step adapts so that about `samples_per_batch` samples are evaluated (few
rays while the occupancy grid is still full, more once empty space is skipped).

With `fit.grow_from` the tensorial grid is fitted coarse to fine (TensoRF): it starts that many
cells across and is resampled to a finer grid at each fraction of the budget in `fit.grow_at`
(the same share of the budget the lr schedule follows), reaching encoder.resolution at the
last; a fit that ends earlier is resampled to encoder.resolution before it is saved, so the
checkpoint always matches its config. Adam's moments of the resampled tensors start afresh.

With `fit.depth` > 0 each step adds `fit.depth_rays` rays through sparse points triangulated
from the training views, whose weights are pulled to the points' depths
(factory/nerf/depth_prior.py; the triangulation counts against the budget).

With `occupancy.min_views` = k, once fitting ends the grid's cells fewer than k training views
see are emptied (factory/nerf/visibility.py), before the refresh and the held-out PSNR.

`fit.max_seconds`, when set, bounds the whole call (wall clock, from `started`): fitting stops
when one more step (at the mean step time so far) would overrun the budget less its
`finish_share`; the rest goes to the occupancy grid's refresh (as many lattice points per cell
as fit in half of the time left, cut short at that half) and the held-out PSNR
(factory/nerf/heldout.py: a random sample of the held-out pixels when all do not fit).

Writes ``SCENE/nerf/model.pt`` and ``SCENE/fit.json`` once fitting ends, then fit.json again
with the held-out result. fit.json: {status ("evaluating" | "done" | "interrupted"),
interrupted_during (null | "fitting" | "grid refresh" | "held-out evaluation"), preset, steps
(done), target_steps, grid_growth rows {step, resolution} (the tensorial grid's side from
that step on; [] without fit.grow_from), seconds (the fitting steps only), wall_seconds (the call so far), budget
(null | {max_seconds, fit_seconds, finish_seconds}), grid_refresh {points_per_side, points
(lattice points done of points_per_side^3; 0: the grid of the last training update kept),
seconds}, psnr_curve rows {step, seconds, train_psnr, heldout_psnr|null,
heldout_pixels|null}, heldout_psnr (dB | null), heldout (the held-out result, see heldout.py |
null), heldout_views, train_views, occupied_fraction, seen_fraction (of the grid's cells
at least occupancy.min_views training views see; null when min_views is 0), depth_points
(with fit.depth: {points triangulated, rays kept, seconds}; else null), exposure (with
fit.exposure: {gain, bias} per training view, factory/nerf/exposure.py; else null), device, space (the scene's capture kind,
what decided it, and the contraction, bound and background fitted with; "auto": those taken
from the kind, factory/space_model.py; with contraction "ndc" also ndc {ref_from_world, scale}), config (as fitted, "auto" resolved)}.

A set `stop` (an Event: a signal handler's) ends the call early and keeps what was done: during
fitting, the model of the steps done so far is saved (no grid refresh, no held-out PSNR) and
fit.json marks it interrupted; before the first step nothing is written.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from common.config import to_dict
from factory.errors import FactoryError
from factory.nerf.config import NerfConfig
from factory.nerf.depth_prior import DepthRays, depth_loss
from factory.nerf.exposure import Exposure
from factory.nerf.heldout import heldout_psnr, psnr
from factory.nerf.model import NerfModel, save_checkpoint
from factory.nerf.occupancy import REFRESH_POINTS_PER_SIDE
from factory.nerf.render import distortion_loss, far_bound, render_rays
from factory.nerf.space import ndc_frame
from factory.space_model import capture_kind, resolve_space
from factory.nerf.views import RayBatches, split_views
from factory.nerf.visibility import cell_view_counts
from factory.scene import Scene


def _is_set(stop) -> bool:
    return stop is not None and stop.is_set()


def _write_report(scene_root: Path, report: dict) -> None:
    """fit.json, atomically (a kill mid-write leaves the previous one)."""
    path = scene_root / "fit.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=1))
    tmp.replace(path)


def grid_sides(grow_from: int, final: int, growths: int) -> list[int]:
    """The grid's side after each of `growths` resamplings: geometric from grow_from to final."""
    return [round(grow_from * (final / grow_from) ** (k / growths)) for k in range(1, growths + 1)]


def _check_growth(config: NerfConfig) -> None:
    fc, final = config.fit, config.encoder.resolution
    if not fc.grow_from:
        return
    if config.encoder.kind != "tensorf":
        raise FactoryError(f"fit.grow_from={fc.grow_from}: coarse-to-fine growth is defined for encoder.kind=tensorf only; "
                           f"set fit.grow_from=0")
    if fc.grow_from >= final:
        raise FactoryError(f"fit.grow_from={fc.grow_from}: must be below encoder.resolution={final}, the side it grows to; "
                           f"lower it or set fit.grow_from=0")
    if not fc.grow_at or any(b <= a for a, b in zip(fc.grow_at, fc.grow_at[1:])):
        raise FactoryError(f"fit.grow_at={list(fc.grow_at)}: give the increasing fractions of the budget at which the grid "
                           f"grows, e.g. fit.grow_at=[0.1,0.2,0.35]")


def _resample(model: NerfModel, resolution: int, opt: torch.optim.Optimizer | None = None) -> None:
    """Resample the field's tensorial grid; the optimizer's encoder group (the first) then holds
    the new tensors, with no moments yet."""
    encoder = model.field.encoder
    old = list(encoder.parameters())
    encoder.resample(resolution)
    if opt is not None:
        for p in old:
            opt.state.pop(p, None)
        opt.param_groups[0]["params"] = list(encoder.parameters())


def fit_scene(scene_root: str | Path, config: NerfConfig, progress: bool = True, device: str = "cpu",
              stop=None, started: float | None = None) -> dict:
    """Fit the NeRF of the scene at `scene_root`; writes the checkpoint and fit.json -> the
    fit.json content (status "interrupted" and steps 0, written nowhere, when `stop` was set
    before the first step). `started`: time.monotonic() when fit.max_seconds began to count
    (default: now)."""
    from tqdm import tqdm
    started = time.monotonic() if started is None else started
    scene = Scene.load(scene_root)
    capture = capture_kind(scene_root)
    config, space = resolve_space(config, capture["kind"])     # "auto" settings from the capture kind
    space = {**capture, **space}
    fc = config.fit
    train_ids, held_ids = split_views(len(scene.frames), fc.heldout_every)
    if fc.tv > 0 and config.encoder.kind != "tensorf":
        raise FactoryError(f"fit.tv={fc.tv}: total variation is defined for encoder.kind=tensorf only; set fit.tv=0")
    _check_growth(config)
    if len(train_ids) < 2:
        raise FactoryError(f"{scene_root}: {len(scene.frames)} images; a NeRF needs at least 3")
    if fc.steps < 1:
        raise FactoryError(f"fit.steps={fc.steps}: a fit needs at least 1 step")
    budget, fit_end, deadline = None, math.inf, math.inf
    if fc.max_seconds > 0:
        finish = fc.max_seconds * fc.finish_share
        budget = {"max_seconds": fc.max_seconds, "fit_seconds": round(fc.max_seconds - finish, 3),
                  "finish_seconds": round(finish, 3)}
        fit_end, deadline = started + fc.max_seconds - finish, started + fc.max_seconds
    torch.manual_seed(fc.seed)
    gen = torch.Generator(device=device).manual_seed(fc.seed)
    ndc = None
    if config.render.contraction == "ndc":                     # the reference camera of the training views
        views = [scene.frames[i] for i in train_ids]
        ndc = ndc_frame(np.stack([f.cam_from_world for f in views]), np.stack([f.K for f in views]),
                        np.array([(f.height, f.width) for f in views]), scene.near, scene.far)
        space["ndc"] = {"ref_from_world": ndc[0].tolist(), "scale": ndc[1].tolist()}
    model = NerfModel(config, scene.near, scene.far, ndc).to(device)
    sides, growth = [], []
    if fc.grow_from:
        sides = grid_sides(fc.grow_from, config.encoder.resolution, len(fc.grow_at))
        _resample(model, fc.grow_from)
        growth.append({"step": 0, "resolution": fc.grow_from})
    data = RayBatches(scene, train_ids, device)
    held = RayBatches(scene, held_ids, device) if held_ids else None
    depth = DepthRays(scene, train_ids, data.K, data.pose) if fc.depth > 0 else None
    t_far = far_bound(scene.far, config.render)
    exposure = Exposure(len(train_ids)).to(device) if fc.exposure else None
    groups = [{"params": model.field.encoder.parameters(), "lr": fc.lr},
              {"params": model.field.mlp_parameters(), "lr": fc.mlp_lr}]
    if exposure is not None:
        groups.append({"params": exposure.parameters(), "lr": fc.mlp_lr})
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15)
    base_lrs = [g["lr"] for g in opt.param_groups]
    rays = fc.batch_rays
    curve, seconds, occupied, step = [], 0.0, 1.0, 0
    loop_start = time.monotonic()
    bar = tqdm(total=fc.steps, desc=f"fit {scene.name}", unit="step", disable=not progress)
    while step < fc.steps and not _is_set(stop):
        step += 1
        t0 = time.perf_counter()
        # share of the budget used: of the steps, or of the fitting time
        spent = max(step / fc.steps, (time.monotonic() - loop_start) / max(fit_end - loop_start, 1e-9))
        while growth and len(growth) <= len(sides) and spent >= fc.grow_at[len(growth) - 1]:
            growth.append({"step": step, "resolution": sides[len(growth) - 1]})
            _resample(model, growth[-1]["resolution"], opt)
        decay = fc.lr_decay ** min(spent, 1.0)
        for g, lr in zip(opt.param_groups, base_lrs):
            g["lr"] = lr * decay
        o, d, target, image = data.sample(rays, gen, fc.pixel_jitter)
        out = render_rays(model, o, d, scene.near, scene.far, perturb=True, generator=gen)
        rgb = out["rgb"] if exposure is None else exposure(out["rgb"], image)
        mse = F.mse_loss(rgb, target)
        loss = mse if fc.loss == "l2" else F.huber_loss(rgb, target, delta=fc.huber_delta)
        if fc.distortion > 0 and spent > fc.distortion_from:
            loss = loss + fc.distortion * distortion_loss(out["weights"], out["u"])
        if fc.tv > 0:
            loss = loss + fc.tv * model.field.encoder.total_variation()
        if depth is not None and len(depth):
            po, pd, z = depth.sample(fc.depth_rays, gen)
            along = render_rays(model, po, pd, scene.near, scene.far, perturb=True, generator=gen)
            loss = loss + fc.depth * depth_loss(along["weights"], along["t"], along["ao"], t_far, z)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        oc = config.occupancy
        if oc.enabled and step >= oc.warmup_steps and step % oc.update_every == 0:
            occupied = model.update_grid(gen)
        rays = int(min(fc.max_batch_rays, max(256, rays * fc.samples_per_batch / max(out["evaluated"], 1))))
        seconds += time.perf_counter() - t0
        train_psnr = psnr(mse.item())
        now = time.monotonic()                                         # stop before a step would overrun
        last = step == fc.steps or now + (now - loop_start) / step >= fit_end or _is_set(stop)
        if step % fc.log_every == 0 or last:
            check = None
            if held is not None and fc.eval_every and step % fc.eval_every == 0 and not _is_set(stop):
                # a check during fitting gets at most the final evaluation's share of the budget
                check = heldout_psnr(model, held, held_ids, None if budget is None else
                                     max(0.0, min(budget["finish_seconds"], fit_end - time.monotonic())), stop=stop)
            curve.append({"step": step, "seconds": round(seconds, 3), "train_psnr": round(train_psnr, 3),
                          "heldout_psnr": check and check["psnr"], "heldout_pixels": check and check["pixels_evaluated"]})
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.4f}", psnr=f"{train_psnr:.2f}", rays=rays, occ=f"{occupied:.2f}")
        if last:
            break
    bar.close()
    interrupted = "fitting" if _is_set(stop) else None
    if step == 0:
        return {"status": "interrupted", "interrupted_during": interrupted, "steps": 0, "target_steps": fc.steps}
    if growth and growth[-1]["resolution"] != config.encoder.resolution:     # ended before its last growth
        growth.append({"step": step, "resolution": config.encoder.resolution})
        _resample(model, config.encoder.resolution)
    seen = None
    if config.occupancy.enabled and config.occupancy.min_views:       # before the refresh, so it keeps them empty
        counts = cell_view_counts(model, data.K, data.pose, data.size)
        seen = round(model.grid.restrict(counts >= config.occupancy.min_views), 4)
    refresh = {"points_per_side": 0, "points": 0, "seconds": 0.0}
    if config.occupancy.enabled and not interrupted:
        began = time.monotonic()
        until = None if budget is None else began + (deadline - began) / 2
        side = REFRESH_POINTS_PER_SIDE if budget is None else model.grid.refresh_points(until - began)
        if side:
            occupied, points = model.refresh_grid(side, stop, until)
            refresh = {"points_per_side": side, "points": points, "seconds": round(time.monotonic() - began, 3)}
            if _is_set(stop):
                interrupted = "grid refresh"
    save_checkpoint(model, scene.root, step)
    report = {"status": "interrupted" if interrupted else "evaluating" if held is not None else "done",
              "interrupted_during": interrupted, "preset": config.preset, "steps": step, "target_steps": fc.steps,
              "grid_growth": growth, "seconds": round(seconds, 3), "wall_seconds": round(time.monotonic() - started, 3), "budget": budget,
              "grid_refresh": refresh, "psnr_curve": curve, "heldout_psnr": None, "heldout": None,
              "heldout_views": held_ids, "train_views": len(train_ids), "occupied_fraction": round(occupied, 4),
              "seen_fraction": seen, "depth_points": None if depth is None else depth.record,
              "exposure": None if exposure is None else exposure.record(),
              "device": str(device), "space": space, "config": to_dict(config)}
    _write_report(scene.root, report)
    if report["status"] == "evaluating":
        result = heldout_psnr(model, held, held_ids, None if budget is None else max(0.0, deadline - time.monotonic()),
                              progress=progress, stop=stop)
        interrupted = "held-out evaluation" if result["stopped"] == "interrupted" else None
        report.update(status="interrupted" if interrupted else "done", interrupted_during=interrupted,
                      heldout_psnr=result["psnr"], heldout=result, wall_seconds=round(time.monotonic() - started, 3))
        _write_report(scene.root, report)
    return report
