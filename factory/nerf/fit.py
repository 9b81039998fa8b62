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
`finish_share` (ended so before `fit.min_steps`, the fit is left unfinished: interrupted during
"budget", resumable; no grid refresh, no held-out PSNR); the rest goes to the occupancy grid's refresh (as many lattice points per cell
as fit in half of the time left, cut short at that half) and the held-out PSNR
(factory/nerf/heldout.py: a random sample of the held-out pixels when all do not fit).

Once fitting ends, writes ``SCENE/nerf/resume.pt`` (what `resume_fit` needs to go on) and the
candidate ``SCENE/nerf/candidate.pt`` + ``candidate.json``, then candidate.json again with the
held-out result; a finished candidate then replaces the finished model ``SCENE/nerf/model.pt``
+ ``SCENE/fit.json`` or stays beside it (factory/nerf/lifecycle.py: the first, a better
held-out PSNR, or `force`; the replaced one kept as nerf/previous.*). The report (fit.json,
candidate.json) is a `FitReport` (factory/nerf/report.py: its fields are the file's keys).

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
from dataclasses import dataclass, replace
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
from factory.nerf.report import FitReport
from factory.nerf.space import ndc_frame
from factory.nerf.space_model import capture_kind, resolve_space
from factory.nerf.views import RayBatches, split_views
from factory.nerf.visibility import cell_view_counts
from factory.nerf.volume_render import distortion_loss, far_bound, render_rays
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
        config = from_dict(NerfConfig, state["config"], source="its config")
    except (ConfigError, KeyError) as e:
        raise FactoryError(f"fit state from another NS-Factory version ({e}); fit afresh with `nsf scene fit`") from None
    return replace(config, fit=replace(config.fit, max_seconds=max_seconds))


def _validate(scene: Scene, config: NerfConfig, train_ids: list[int], held_ids: list[int]) -> None:
    """FactoryError naming the fix for a config or scene a fit cannot run with."""
    fc = config.fit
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


@dataclass(frozen=True)
class StepLog:
    """What one `NerfFitter.step` did, for the progress line."""

    train_psnr: float
    """PSNR of the step's ray batch (dB)"""
    loss: float
    """the step's loss, all terms"""
    heldout_psnr: float | None
    """the held-out check's PSNR when this step ran one (fit.eval_every), else None"""
    last: bool
    """fitting ends after this step: its target steps, the budget's fitting time, or a stop"""


class NerfFitter:
    """One fit of a scene's NeRF: the model, the optimizer, the ray-sampling generator and the
    budget, built in __init__ (from `resume`, an unfinished fit's resume.pt state, when given);
    `step` does one Adam step, `fit` steps until the fit ends, `finish` writes the candidate and
    its held-out result and settles it (module docstring). `started`: time.monotonic() when
    fit.max_seconds began to count (default: now)."""

    def __init__(self, scene_root: str | Path, config: NerfConfig, device: str = "cpu",
                 started: float | None = None, resume: dict | None = None):
        self.started = time.monotonic() if started is None else started
        self.device = device
        self.scene = scene = Scene.load(scene_root)
        if resume is None:
            capture = capture_kind(scene_root)
            config, space = resolve_space(config, capture["kind"])     # "auto" settings from the capture kind
            space = {**capture, **space}
        else:
            space = resume["space"]
        self.config, fc = config, config.fit
        self.train_ids, self.held_ids = split_views(len(scene.frames), fc.heldout_every)
        _validate(scene, config, self.train_ids, self.held_ids)
        self.budget, self.fit_end, self.deadline = None, math.inf, math.inf
        if fc.max_seconds > 0:
            finish = fc.max_seconds * fc.finish_share
            self.budget = {"max_seconds": fc.max_seconds, "fit_seconds": round(fc.max_seconds - finish, 3),
                           "finish_seconds": round(finish, 3)}
            self.fit_end, self.deadline = self.started + fc.max_seconds - finish, self.started + fc.max_seconds
        torch.manual_seed(fc.seed)
        self.gen = torch.Generator(device=device).manual_seed(fc.seed)
        ndc = None
        if resume is not None and "ndc_scale" in resume["model"]:
            ndc = (resume["model"]["ndc_from_world"], resume["model"]["ndc_scale"])
        elif config.render.contraction == "ndc":                   # the reference camera of the training views
            views = [scene.frames[i] for i in self.train_ids]
            ndc = ndc_frame(np.stack([f.cam_from_world for f in views]), np.stack([f.K for f in views]),
                            np.array([(f.height, f.width) for f in views]), scene.near, scene.far)
            space["ndc"] = {"ref_from_world": ndc[0].tolist(), "scale": ndc[1].tolist()}
        self.space = space
        self.model = model = NerfModel(config, scene.near, scene.far, ndc).to(device)
        self.sides, self.growth = [], []
        if fc.grow_from:
            self.sides = grid_sides(fc.grow_from, config.encoder.resolution, len(fc.grow_at))
            self.growth = list(resume["growth"]) if resume is not None else [{"step": 0, "resolution": fc.grow_from}]
            _resample(model, self.growth[-1]["resolution"])
        self.data = RayBatches(scene, self.train_ids, device)
        self.held = RayBatches(scene, self.held_ids, device) if self.held_ids else None
        self.depth = DepthRays(scene, self.train_ids, self.data.K, self.data.pose) if fc.depth > 0 else None
        self.t_far = far_bound(scene.far, config.render)
        self.exposure = Exposure(len(self.train_ids)).to(device) if fc.exposure else None
        groups = [{"params": model.field.encoder.parameters(), "lr": fc.lr},
                  {"params": model.field.mlp_parameters(), "lr": fc.mlp_lr}]
        if self.exposure is not None:
            groups.append({"params": self.exposure.parameters(), "lr": fc.mlp_lr})
        self.opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15)
        self.base_lrs = [g["lr"] for g in self.opt.param_groups]
        self.rays = fc.batch_rays
        self.curve, self.seconds, self.occupied, self.steps, self.spent = [], 0.0, 1.0, 0, 0.0
        self.resumed_at, self.wall_before = [], 0.0
        if resume is not None:                                     # go on where the unfinished fit stopped
            model.load_state_dict(resume["model"])
            self.opt.load_state_dict(resume["optimizer"])
            if self.exposure is not None:
                self.exposure.load_state_dict(resume["exposure"])
            self.rays, self.curve, self.seconds, self.occupied, self.steps, self.spent = (
                resume[k] for k in ("rays", "curve", "seconds", "occupied", "step", "spent"))
            # (a resume.pt of an earlier version has neither: the generator's size check still holds)
            _restore_generator(self.gen, resume["generator"], resume.get("device", str(device)), fc.seed + self.steps)
            model.grid.cells_per_second = resume.get("cells_per_second")
            self.resumed_at, self.wall_before = [*resume["resumed_at"], self.steps], resume["wall_seconds"]
        self.first, self.spent_before = self.steps, self.spent
        self.loop_start = time.monotonic()

    @classmethod
    def resumed(cls, scene_root: str | Path, max_seconds: float = 0.0, device: str = "cpu",
                started: float | None = None) -> NerfFitter:
        """The fitter that continues the scene's unfinished fit (lifecycle.load_resume:
        FactoryError when there is none) within max_seconds."""
        state = load_resume(scene_root)
        return cls(scene_root, resumed_config(state, max_seconds), device, started, resume=state)

    def _wall_seconds(self) -> float:
        return self.wall_before + time.monotonic() - self.started

    def step(self, stop=None) -> StepLog:
        """One Adam step on a batch of rays (the lr decayed and the grid grown by the share of the
        budget spent; the occupancy grid updated on its steps; the psnr curve's row on a log
        step) -> what it did."""
        fc, model, opt, scene = self.config.fit, self.model, self.opt, self.scene
        self.steps += 1
        step = self.steps
        t0 = time.perf_counter()
        # share of the budget used: of the steps, or of the fitting time
        # (a resumed fit spreads the share left over its own budget)
        self.spent = spent = max(step / fc.steps, self.spent_before + (1 - self.spent_before) *
                                 (time.monotonic() - self.loop_start) / max(self.fit_end - self.loop_start, 1e-9))
        growth = self.growth
        while growth and len(growth) <= len(self.sides) and spent >= fc.grow_at[len(growth) - 1]:
            growth.append({"step": step, "resolution": self.sides[len(growth) - 1]})
            _resample(model, growth[-1]["resolution"], opt)
        decay = fc.lr_decay ** min(spent, 1.0)
        for g, lr in zip(opt.param_groups, self.base_lrs):
            g["lr"] = lr * decay
        o, d, target, image = self.data.sample(self.rays, self.gen, fc.pixel_jitter)
        out = render_rays(model, o, d, scene.near, scene.far, perturb=True, generator=self.gen)
        rgb = out["rgb"] if self.exposure is None else self.exposure(out["rgb"], image)
        mse = F.mse_loss(rgb, target)
        loss = mse if fc.loss == "l2" else F.huber_loss(rgb, target, delta=fc.huber_delta)
        if fc.distortion > 0 and spent > fc.distortion_from:
            loss = loss + fc.distortion * distortion_loss(out["weights"], out["u"])
        if fc.tv > 0:
            loss = loss + fc.tv * model.field.encoder.total_variation()
        if self.depth is not None and len(self.depth):
            po, pd, z = self.depth.sample(fc.depth_rays, self.gen)
            along = render_rays(model, po, pd, scene.near, scene.far, perturb=True, generator=self.gen)
            loss = loss + fc.depth * depth_loss(along["weights"], along["t"], along["ao"], self.t_far, z)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        oc = self.config.occupancy
        if oc.enabled and step >= oc.warmup_steps and step % oc.update_every == 0:
            self.occupied = model.update_grid(self.gen)
        self.rays = int(min(fc.max_batch_rays, max(256, self.rays * fc.samples_per_batch / max(out["evaluated"], 1))))
        self.seconds += time.perf_counter() - t0
        train_psnr = psnr(mse.item())
        now = time.monotonic()                                         # stop before a step would overrun
        last = (step == fc.steps or now + (now - self.loop_start) / (step - self.first) >= self.fit_end
                or _is_set(stop))
        check = None
        if step % fc.log_every == 0 or last:
            if self.held is not None and fc.eval_every and step % fc.eval_every == 0 and not _is_set(stop):
                # a check during fitting gets at most the final evaluation's share of the budget
                check = heldout_psnr(model, self.held, self.held_ids, None if self.budget is None else
                                     max(0.0, min(self.budget["finish_seconds"], self.fit_end - time.monotonic())),
                                     stop=stop)
            self.curve.append({"step": step, "seconds": round(self.seconds, 3), "train_psnr": round(train_psnr, 3),
                               "heldout_psnr": check and check["psnr"],
                               "heldout_pixels": check and check["pixels_evaluated"]})
        return StepLog(train_psnr, loss.item(), check["psnr"] if check else None, last)

    def fit(self, stop=None, progress: bool = True) -> None:
        """Steps until the target steps, the budget's fitting time or `stop`, with a progress bar."""
        from common.progress import Progress
        fc = self.config.fit
        # against the budget that stops the loop: its steps, or this call's seconds until fitting ends
        bar = Progress(f"fit {self.scene.name}", fc.steps, "step", initial=self.steps,
                       seconds=None if self.budget is None else self.fit_end - self.started,
                       since=self.started, enabled=progress)
        while self.steps < fc.steps and not _is_set(stop):
            log = self.step(stop)
            if log.heldout_psnr is not None:
                bar.set(**{"held-out psnr": f"{log.heldout_psnr:.2f}"})
            bar.update(psnr=f"{log.train_psnr:.2f}", loss=f"{log.loss:.4f}", rays=self.rays, occ=f"{self.occupied:.2f}")
            if log.last:
                break
        bar.close()

    def _save_resume(self) -> None:
        """What `resumed` needs to go on, at the training grid's side (kept until the fit is done)."""
        save_resume(self.scene.root, {
            "config": to_dict(self.config), "space": self.space, "step": self.steps, "growth": self.growth,
            "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.opt.state_dict(),
            "exposure": None if self.exposure is None else self.exposure.state_dict(),
            "generator": self.gen.get_state(), "device": str(self.device),
            "cells_per_second": self.model.grid.cells_per_second, "rays": self.rays, "seconds": self.seconds,
            "curve": self.curve, "spent": self.spent, "occupied": self.occupied, "resumed_at": self.resumed_at,
            "wall_seconds": self._wall_seconds()})

    def finish(self, stop=None, progress: bool = True, force: bool = False) -> FitReport | None:
        """After `fit`: resume.pt, the candidate and its report, the held-out PSNR, then
        lifecycle.settle (`force`: the candidate replaces the finished model) -> the report as
        written; None (nothing written) when `stop` came before the first step."""
        config, model, scene = self.config, self.model, self.scene
        interrupted = "fitting" if _is_set(stop) else None
        if self.steps == self.first and interrupted:
            return None
        if interrupted is None and self.steps < min(config.fit.min_steps, config.fit.steps):
            interrupted = "budget"                      # the budget ran out first: not a model to render from
        self._save_resume()
        growth = self.growth
        if growth and growth[-1]["resolution"] != config.encoder.resolution:     # ended before its last growth
            growth.append({"step": self.steps, "resolution": config.encoder.resolution})
            _resample(model, config.encoder.resolution)
        seen = None
        if config.occupancy.enabled and config.occupancy.min_views:       # before the refresh, so it keeps them empty
            counts = cell_view_counts(model, self.data.K, self.data.pose, self.data.size)
            seen = round(model.grid.restrict(counts >= config.occupancy.min_views), 4)
        refresh = {"points_per_side": 0, "points": 0, "seconds": 0.0}
        if config.occupancy.enabled and not interrupted:
            began = time.monotonic()
            until = None if self.budget is None else began + (self.deadline - began) / 2
            side = REFRESH_POINTS_PER_SIDE if self.budget is None else model.grid.refresh_points(until - began)
            if side:
                self.occupied, points = model.refresh_grid(side, stop, until)
                refresh = {"points_per_side": side, "points": points, "seconds": round(time.monotonic() - began, 3)}
                if _is_set(stop):
                    interrupted = "grid refresh"
        ckpt, report_path = model_paths(scene.root, "candidate")
        save_checkpoint(model, ckpt, self.steps)
        report = FitReport(
            status="interrupted" if interrupted else "evaluating" if self.held is not None else "done",
            interrupted_during=interrupted, preset=config.preset, steps=self.steps, target_steps=config.fit.steps,
            grid_growth=growth, seconds=round(self.seconds, 3), wall_seconds=round(self._wall_seconds(), 3),
            budget=self.budget, resumed_at=self.resumed_at, grid_refresh=refresh, psnr_curve=self.curve,
            heldout_psnr=None, heldout=None, heldout_views=self.held_ids, train_views=len(self.train_ids),
            occupied_fraction=round(self.occupied, 4), seen_fraction=seen,
            depth_points=None if self.depth is None else self.depth.record,
            exposure=None if self.exposure is None else self.exposure.record(),
            device=str(self.device), space=self.space, config=to_dict(config), outcome=None, compared_with=None)
        write_report(report_path, report)
        if report.status == "evaluating":
            result = heldout_psnr(model, self.held, self.held_ids, None if self.budget is None else
                                  max(0.0, self.deadline - time.monotonic()), progress=progress, stop=stop)
            interrupted = "held-out evaluation" if result["stopped"] == "interrupted" else None
            report = replace(report, status="interrupted" if interrupted else "done", interrupted_during=interrupted,
                             heldout_psnr=result["psnr"], heldout=result, wall_seconds=round(self._wall_seconds(), 3))
            write_report(report_path, report)
        return settle(scene.root, report, force) if report.status == "done" else report

    def run(self, stop=None, progress: bool = True, force: bool = False) -> FitReport | None:
        """`fit`, then `finish`."""
        self.fit(stop, progress)
        return self.finish(stop, progress, force)


def resume_fit(scene_root: str | Path, max_seconds: float = 0.0, progress: bool = True, device: str = "cpu",
               stop=None, started: float | None = None, force: bool = False) -> FitReport | None:
    """Continue the scene's unfinished fit (lifecycle.load_resume: FactoryError when there is
    none) within max_seconds -> as fit_scene."""
    return NerfFitter.resumed(scene_root, max_seconds, device, started).run(stop, progress, force)


def fit_scene(scene_root: str | Path, config: NerfConfig, progress: bool = True, device: str = "cpu",
              stop=None, started: float | None = None, force: bool = False) -> FitReport | None:
    """Fit the NeRF of the scene at `scene_root` as the candidate, which then replaces the
    finished model or not (lifecycle.settle; `force`: it does) -> the report as written (None,
    nothing written, when `stop` was set before its first step). `started`: time.monotonic()
    when fit.max_seconds began to count (default: now)."""
    return NerfFitter(scene_root, config, device, started).run(stop, progress, force)
