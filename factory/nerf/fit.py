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

Once fitting ends, writes ``SCENE/nerf/resume.pt`` (what `resume_fit` needs to go on) and the
candidate ``SCENE/nerf/candidate.pt`` + ``candidate.json``, then candidate.json again with the
held-out result; a finished candidate then replaces the finished model ``SCENE/nerf/model.pt``
+ ``SCENE/fit.json`` or stays beside it (factory/nerf/lifecycle.py: the first, a better
held-out PSNR, or `force`; the replaced one kept as nerf/previous.*). The report (fit.json,
candidate.json): {status ("evaluating" | "done" | "interrupted"),
interrupted_during (null | "fitting" | "grid refresh" | "held-out evaluation"), preset, steps
(done), target_steps, grid_growth rows {step, resolution} (the tensorial grid's side from
that step on; [] without fit.grow_from), seconds (the fitting steps only), wall_seconds (the calls
so far, resumed ones added), budget (null | {max_seconds, fit_seconds, finish_seconds}: the last
call's), resumed_at (the steps at which resume_fit went on; [] for one call), grid_refresh {points_per_side, points
(lattice points done of points_per_side^3; 0: the grid of the last training update kept),
seconds}, psnr_curve rows {step, seconds, train_psnr, heldout_psnr|null,
heldout_pixels|null}, heldout_psnr (dB | null), heldout (the held-out result, see heldout.py |
null), heldout_views, train_views, occupied_fraction, seen_fraction (of the grid's cells
at least occupancy.min_views training views see; null when min_views is 0), depth_points
(with fit.depth: {points triangulated, rays kept, seconds}; else null), exposure (with
fit.exposure: {gain, bias} per training view, factory/nerf/exposure.py; else null), device, space (the scene's capture kind,
what decided it, and the contraction, bound and background fitted with; "auto": those taken
from the kind, factory/space_model.py; with contraction "ndc" also ndc {ref_from_world, scale}), config (as fitted, "auto" resolved),
outcome (null until done; then "first" | "better" | "forced": it became the finished model,
"kept": the finished model stayed and this is the candidate), compared_with (null | the
finished model's {preset, status, steps, heldout_psnr, heldout_views} it was weighed against)}.

A set `stop` (an Event: a signal handler's) ends the call early and keeps what was done: during
fitting, the model of the steps done so far is saved as the candidate (no grid refresh, no
held-out PSNR), its report marks it interrupted and resume.pt stays; the finished model is
untouched; before the first step nothing is written.

`resume_fit` continues an unfinished fit from resume.pt with the config it was fitted with (a
new one's preset, steps and keys do not apply) towards its target steps, within the budget of
the resuming call alone (`max_seconds`, counted from `started`, split as above): the lr
schedule and grid growth go on from the share of the budget spent when it stopped (the steps
done of the target, or the time share), the share left spread over the new budget; Adam's
moments, the ray-sampling generator, the rays per step, the exposure, the occupancy grid's
measured update rate (which sizes a budgeted refresh) and the psnr curve go on as they were.
A fit resumed on another kind of device (resume.pt's "device", e.g. cuda then cpu) cannot take
over its generator's state: the generator is re-seeded with fit.seed + the steps done, so that
resume is deterministic but not bit-exact with the fit never interrupted.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from common.config import ConfigError, from_dict, to_dict
from factory.errors import FactoryError
from factory.nerf.config import NerfConfig
from factory.nerf.depth_prior import DepthRays, depth_loss
from factory.nerf.exposure import Exposure
from factory.nerf.heldout import heldout_psnr, psnr
from factory.nerf.lifecycle import load_resume, model_paths, save_resume, settle, write_report
from factory.nerf.model import NerfModel, save_checkpoint
from factory.nerf.occupancy import REFRESH_POINTS_PER_SIDE
from factory.nerf.render import distortion_loss, far_bound, render_rays
from factory.nerf.space import ndc_frame
from factory.space_model import capture_kind, resolve_space
from factory.nerf.views import RayBatches, split_views
from factory.nerf.visibility import cell_view_counts
from factory.scene import Scene


MIN_TRAIN_VIEWS = 3       # a fit on fewer is refused: two views leave depth along their rays unconstrained


def _is_set(stop) -> bool:
    return stop is not None and stop.is_set()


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


def _restore_generator(gen: torch.Generator, state: torch.Tensor, saved_on: str, seed: int) -> None:
    """Continue `gen` from the `state` a fit on device `saved_on` saved; another kind of device
    (or a state of another size) gets `seed` instead (`resume_fit`: not bit-exact then)."""
    if torch.device(saved_on).type == gen.device.type and state.numel() == gen.get_state().numel():
        gen.set_state(state)
    else:
        gen.manual_seed(seed)


def resumed_config(state: dict, max_seconds: float) -> NerfConfig:
    """The config an unfinished fit (its resume.pt `state`) was fitted with, "auto" resolved,
    with fit.max_seconds = max_seconds (the budget of the call that resumes it; 0: none)."""
    try:
        config = from_dict(NerfConfig, state["config"], source="its config", stored=True)
    except (ConfigError, KeyError) as e:
        raise FactoryError(f"fit state from another NS-Factory version ({e}); fit afresh with `nsf scene fit`") from None
    return replace(config, fit=replace(config.fit, max_seconds=max_seconds))


def resume_fit(scene_root: str | Path, max_seconds: float = 0.0, **kwargs) -> dict:
    """Continue the scene's unfinished fit (lifecycle.load_resume: FactoryError when there is
    none) within max_seconds -> as fit_scene (kwargs: fit_scene's progress, device, stop,
    started, force)."""
    state = load_resume(scene_root)
    return fit_scene(scene_root, resumed_config(state, max_seconds), resume=state, **kwargs)


def fit_scene(scene_root: str | Path, config: NerfConfig, progress: bool = True, device: str = "cpu",
              stop=None, started: float | None = None, force: bool = False, resume: dict | None = None) -> dict:
    """Fit the NeRF of the scene at `scene_root` as the candidate, which then replaces the
    finished model or not (lifecycle.settle; `force`: it does) -> the report (status
    {status "interrupted", the steps of the state it began from, written False}, written
    nowhere, when `stop` was set before its first step). `started`: time.monotonic() when fit.max_seconds began to count
    (default: now). `resume`: the unfinished fit's state to continue (resume_fit)."""
    from common.progress import Progress
    started = time.monotonic() if started is None else started
    scene = Scene.load(scene_root)
    if resume is None:
        capture = capture_kind(scene_root)
        config, space = resolve_space(config, capture["kind"])     # "auto" settings from the capture kind
        space = {**capture, **space}
    else:
        space = resume["space"]
    fc = config.fit
    train_ids, held_ids = split_views(len(scene.frames), fc.heldout_every)
    if fc.tv > 0 and config.encoder.kind != "tensorf":
        raise FactoryError(f"fit.tv={fc.tv}: total variation is defined for encoder.kind=tensorf only; set fit.tv=0")
    _check_growth(config)
    if len(train_ids) < MIN_TRAIN_VIEWS:
        fix = ("add images" if not held_ids else
               "add images, or train on all of them with --set fit.heldout_every=0 (no held-out PSNR)")
        raise FactoryError(f"scene {scene.name!r}: {len(scene.frames)} images, {len(held_ids)} held out "
                           f"(fit.heldout_every={fc.heldout_every}), {len(train_ids)} to train on; a NeRF needs at "
                           f"least {MIN_TRAIN_VIEWS} training views: {fix}")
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
    if resume is not None and "ndc_scale" in resume["model"]:
        ndc = (resume["model"]["ndc_from_world"], resume["model"]["ndc_scale"])
    elif config.render.contraction == "ndc":                   # the reference camera of the training views
        views = [scene.frames[i] for i in train_ids]
        ndc = ndc_frame(np.stack([f.cam_from_world for f in views]), np.stack([f.K for f in views]),
                        np.array([(f.height, f.width) for f in views]), scene.near, scene.far)
        space["ndc"] = {"ref_from_world": ndc[0].tolist(), "scale": ndc[1].tolist()}
    model = NerfModel(config, scene.near, scene.far, ndc).to(device)
    sides, growth = [], []
    if fc.grow_from:
        sides = grid_sides(fc.grow_from, config.encoder.resolution, len(fc.grow_at))
        growth = list(resume["growth"]) if resume is not None else [{"step": 0, "resolution": fc.grow_from}]
        _resample(model, growth[-1]["resolution"])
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
    curve, seconds, occupied, step, spent, resumed_at, wall_before = [], 0.0, 1.0, 0, 0.0, [], 0.0
    if resume is not None:                                     # go on where the unfinished fit stopped
        model.load_state_dict(resume["model"])
        opt.load_state_dict(resume["optimizer"])
        if exposure is not None:
            exposure.load_state_dict(resume["exposure"])
        rays, curve, seconds, occupied, step, spent = (resume[k] for k in ("rays", "curve", "seconds", "occupied",
                                                                            "step", "spent"))
        # (a resume.pt of an earlier version has neither: the generator's size check still holds)
        _restore_generator(gen, resume["generator"], resume.get("device", str(device)), fc.seed + step)
        model.grid.cells_per_second = resume.get("cells_per_second")
        resumed_at, wall_before = [*resume["resumed_at"], step], resume["wall_seconds"]
    first, spent_before = step, spent
    loop_start = time.monotonic()
    # against the budget that stops the loop: its steps, or this call's seconds until fitting ends
    bar = Progress(f"fit {scene.name}", fc.steps, "step", initial=step, seconds=None if budget is None else fit_end - started,
                   since=started, enabled=progress)
    while step < fc.steps and not _is_set(stop):
        step += 1
        t0 = time.perf_counter()
        # share of the budget used: of the steps, or of the fitting time
        # (a resumed fit spreads the share left over its own budget)
        spent = max(step / fc.steps, spent_before + (1 - spent_before) * (time.monotonic() - loop_start)
                    / max(fit_end - loop_start, 1e-9))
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
        last = step == fc.steps or now + (now - loop_start) / (step - first) >= fit_end or _is_set(stop)
        if step % fc.log_every == 0 or last:
            check = None
            if held is not None and fc.eval_every and step % fc.eval_every == 0 and not _is_set(stop):
                # a check during fitting gets at most the final evaluation's share of the budget
                check = heldout_psnr(model, held, held_ids, None if budget is None else
                                     max(0.0, min(budget["finish_seconds"], fit_end - time.monotonic())), stop=stop)
                if check and check["psnr"] is not None:
                    bar.set(**{"held-out psnr": f"{check['psnr']:.2f}"})
            curve.append({"step": step, "seconds": round(seconds, 3), "train_psnr": round(train_psnr, 3),
                          "heldout_psnr": check and check["psnr"], "heldout_pixels": check and check["pixels_evaluated"]})
        bar.update(psnr=f"{train_psnr:.2f}", loss=f"{loss.item():.4f}", rays=rays, occ=f"{occupied:.2f}")
        if last:
            break
    bar.close()
    interrupted = "fitting" if _is_set(stop) else None
    if step == first and interrupted:
        return {"status": "interrupted", "interrupted_during": interrupted, "preset": config.preset, "steps": step,
                "target_steps": fc.steps, "heldout_psnr": None, "written": False}
    # what resume_fit needs to go on, at the training grid's side (kept until the fit is done)
    save_resume(scene.root, {"config": to_dict(config), "space": space, "step": step, "growth": growth,
                             "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                             "optimizer": opt.state_dict(), "exposure": None if exposure is None else exposure.state_dict(),
                             "generator": gen.get_state(), "device": str(device),
                             "cells_per_second": model.grid.cells_per_second, "rays": rays, "seconds": seconds, "curve": curve,
                             "spent": spent, "occupied": occupied, "resumed_at": resumed_at,
                             "wall_seconds": wall_before + time.monotonic() - started})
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
    ckpt, report_path = model_paths(scene.root, "candidate")
    save_checkpoint(model, ckpt, step)
    report = {"status": "interrupted" if interrupted else "evaluating" if held is not None else "done",
              "interrupted_during": interrupted, "preset": config.preset, "steps": step, "target_steps": fc.steps,
              "grid_growth": growth, "seconds": round(seconds, 3), "wall_seconds": round(wall_before + time.monotonic() - started, 3),
              "budget": budget, "resumed_at": resumed_at,
              "grid_refresh": refresh, "psnr_curve": curve, "heldout_psnr": None, "heldout": None,
              "heldout_views": held_ids, "train_views": len(train_ids), "occupied_fraction": round(occupied, 4),
              "seen_fraction": seen, "depth_points": None if depth is None else depth.record,
              "exposure": None if exposure is None else exposure.record(),
              "device": str(device), "space": space, "config": to_dict(config), "outcome": None, "compared_with": None}
    write_report(report_path, report)
    if report["status"] == "evaluating":
        result = heldout_psnr(model, held, held_ids, None if budget is None else max(0.0, deadline - time.monotonic()),
                              progress=progress, stop=stop)
        interrupted = "held-out evaluation" if result["stopped"] == "interrupted" else None
        report.update(status="interrupted" if interrupted else "done", interrupted_during=interrupted,
                      heldout_psnr=result["psnr"], heldout=result,
                      wall_seconds=round(wall_before + time.monotonic() - started, 3))
        write_report(report_path, report)
    return settle(scene.root, report, force) if report["status"] == "done" else report
