"""Stereo triplets rendered from a scene's renderer at sampled poses and baselines.

A triplet is three perfectly rectified views sharing one rotation: the center camera (a
sampled pose), the right camera (the center moved by +b along its own x axis, so
``t_right = t_center - [b, 0, 0]`` in cam_from_world terms) and the left camera (-b), plus the
center's disparity ``d = b * fx / z`` (pixels, z = z-depth of the center view) and its
confidence (its AO, or AO lowered where the NeRF spreads the ray's depth: `label_confidence`).
The right-image pixel of center pixel x is at ``x - d``, the left-image pixel at ``x + d``.

Everything is rendered directly at the learner's sample size (``height`` x ``width``): a
scale augmentation is a focal change and a crop a principal-point shift, so no pixel is
rendered that the learner would throw away.

Units: K and disparities in pixels of the rendered image; poses, baselines and depths in
normalized scene units; OpenCV camera axes (x right, y down, z forward).
"""
from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np
import torch

from common.images import one_colour
from common.record import VIEWS, TripletMeta, TripletRecord
from factory.scene import Scene
from factory.triplets.config import PoseMix, TripletConfig
from factory.triplets.gates import REJECT_FLAT, REJECT_PHOTOMETRIC, photometric_reject, quality_reason, warp_ratio
from factory.triplets.poses import (CENTER, capped_baseline, median_depth, sample_baseline, sample_pose,
                                    stereo_poses)
from factory.triplets.rows import plan_cuts, row_poses, within_reach

RENDERED = ("rgb", "depth", "ao", "inverse_depth_std")   # what render_views returns per view (docs/interfaces.md)


def _render(renderer, K: np.ndarray, poses: np.ndarray, height: int, width: int) -> dict:
    """One render_views call of len(poses) views sharing K."""
    Ks = torch.as_tensor(np.repeat(np.asarray(K)[None], len(poses), axis=0), dtype=torch.float32)
    return renderer.render_views(Ks, torch.as_tensor(poses, dtype=torch.float32), height, width)


def render_stereo_views(renderer, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                        height: int, width: int) -> dict:
    """Render (left, center, right) -> {"rgb" [3,H,W,3], "depth" [3,H,W], "ao" [3,H,W]} tensors,
    in one render_views call of three views."""
    return _render(renderer, K, stereo_poses(cam_from_world, baseline), height, width)


def _to_uint8(rgb: torch.Tensor) -> np.ndarray:
    return (rgb.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).cpu().numpy()


def label_confidence(views: dict, fx: float, baseline: float, spread_scale: float) -> torch.Tensor:
    """The center label's confidence [H,W] in [0,1] (TripletConfig.spread_scale): its AO, times
    exp(-(s / spread_scale)^2) when spread_scale > 0, s = b * fx * inverse_depth_std (pixels)."""
    ao = views["ao"][CENTER].clamp(0.0, 1.0)
    if not spread_scale:
        return ao
    spread = baseline * fx * views["inverse_depth_std"][CENTER]          # [H,W] pixels
    return ao * torch.exp(-(spread / spread_scale) ** 2)


def triplet_record(views: dict, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                   scene: str, version: str, render_seconds: float, spread_scale: float = 0.0) -> TripletRecord:
    """Rendered (left, center, right) views -> the triplet record (`common.record.TripletRecord`).

    Disparity d = b * fx / z on the center view, float32 pixels; 0 where the depth is not
    positive (no surface). Its confidence (the record's ``ao``): `label_confidence`."""
    z = views["depth"][CENTER]
    fx = float(K[0, 0])
    disparity = torch.where(z > 0, baseline * fx / z.clamp_min(1e-12), torch.zeros_like(z))
    left, center, right = (_to_uint8(rgb) for rgb in views["rgb"])
    return TripletRecord(
        left=left, center=center, right=right,
        disparity=disparity.to(torch.float32).cpu().numpy(),
        ao=label_confidence(views, fx, baseline, spread_scale).to(torch.float16).cpu().numpy(),
        meta=TripletMeta(scene=scene, baseline=float(baseline), K=np.asarray(K, np.float64).tolist(),
                         pose=np.asarray(cam_from_world, np.float64).tolist(), nerf_version=str(version),
                         render_seconds=float(render_seconds)))


def render_triplet(renderer, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                   height: int, width: int, scene: str = "") -> dict:
    """Render one triplet (one render_views call of three views) -> triplet record, ungated."""
    start = time.perf_counter()
    views = render_stereo_views(renderer, K, cam_from_world, baseline, height, width)
    return triplet_record(views, K, cam_from_world, baseline, scene, renderer.version,
                          time.perf_counter() - start)


def _cut_reason(record: TripletRecord, config: TripletConfig) -> str | None:
    """The gates a built record passes: no one-colour view, photometric consistency."""
    if any(one_colour(record[view]) for view in VIEWS):
        return REJECT_FLAT
    return REJECT_PHOTOMETRIC if photometric_reject(record, config) else None


def sample_row(renderer, scene: Scene, rng: np.random.Generator,
               config: TripletConfig) -> tuple[list[TripletRecord], list[str]]:
    """Sample a pose and baseline b, render a row of ``config.row_views`` views around the pose
    (factory/triplets/rows.py), cut its triplets and gate each -> (accepted records, reject
    reasons of the others), in row order.

    In disparity mode the sampled pose's view is rendered first (its depth sets b, capped as
    for one triplet) and gated before the rest of the row is rendered; the cut of spacing m
    is allowed when m times the spacing-1 target disparity lies in disparity_range, and each
    view picks, among its allowed spacings, the one nearest a target drawn in that range (in
    paper mode: m b in baselines, nearest a baseline drawn from them). The other views are
    rendered in one call, only those some cut uses. Each record's render_seconds is the row's
    time shared among its cuts."""
    start = time.perf_counter()
    H, W, n = config.height, config.width, config.row_views // 2
    K, pose = sample_pose(scene, rng, config)
    centers = np.stack([f.camera_center for f in scene.frames])
    rendered: dict[int, dict] = {}
    if config.baseline_mode == "disparity":
        first = _render(renderer, K, pose[None], H, W)
        reason = quality_reason(first, config)
        if reason:
            return [], [reason]
        rendered[0] = {key: first[key][0] for key in RENDERED}
        baseline = sample_baseline(rng, config, fx=float(K[0, 0]), center_depth=rendered[0]["depth"],
                                   center_ao=rendered[0]["ao"])
        if config.max_reach:
            baseline = capped_baseline(baseline, pose, centers, config.max_reach)
        unit = baseline * float(K[0, 0]) / median_depth(rendered[0]["depth"], rendered[0]["ao"], config.ao_threshold)
        lo, hi = config.disparity_range
        allowed = [lo <= m * unit <= hi for m in range(1, n + 1)]
        draw = functools.partial(rng.uniform, lo, hi)          # a cut's target disparity
    else:
        unit = baseline = sample_baseline(rng, config)
        allowed = [bool(np.isclose(m * baseline, config.baselines).any()) for m in range(1, n + 1)]
        draw = functools.partial(rng.choice, config.baselines)  # a cut's target baseline
    offsets = np.arange(-n, n + 1)
    poses = row_poses(pose, baseline, offsets)                                    # [2n+1,3,4]
    R = pose[:, :3]
    view_centers = -R.T @ pose[:, 3] + offsets[:, None] * baseline * R[0]        # [2n+1,3], world
    reachable = within_reach(view_centers, centers, config.max_reach)

    def nearest(spacings: list[int]) -> int:
        target = float(draw())
        return min(spacings, key=lambda m: abs(m * unit - target))

    cuts = plan_cuts(n, allowed, reachable, nearest)
    needed = sorted({k + s * m for k, m in cuts for s in (-1, 0, 1)} - set(rendered))
    views = _render(renderer, K, poses[np.asarray(needed) + n], H, W)
    rendered.update({k: {key: views[key][i] for key in RENDERED} for i, k in enumerate(needed)})
    share = (time.perf_counter() - start) / len(cuts)
    records, reasons = [], []
    for k, m in cuts:
        triplet = {key: torch.stack([rendered[j][key].to(views[key].device) for j in (k - m, k, k + m)])
                   for key in RENDERED}
        reason = quality_reason(triplet, config)
        if reason is None:
            record = triplet_record(triplet, K, poses[k + n], m * baseline, scene.name, renderer.version, share,
                                    config.spread_scale)
            reason = _cut_reason(record, config)
        if reason is None:
            records.append(record)
        else:
            reasons.append(reason)
    return records, reasons


def sample_triplet(renderer, scene: Scene, rng: np.random.Generator,
                   config: TripletConfig) -> tuple[dict | None, str | None]:
    """Sample a pose and baseline, render, gate -> (record, None) or (None, reject reason):
    sample_row with a row of three views (in disparity mode the center is rendered and gated
    first, then left and right in one call)."""
    records, reasons = sample_row(renderer, scene, rng, dataclasses.replace(config, row_views=3))
    return (records[0], None) if records else (None, reasons[0])


TRAINING_VIEWPOINTS = PoseMix(train=1, jitter=0, interpolate=0)     # the paper's poses


def warp_ratio_check(renderer, scene, count: int = 3, height: int = 64,
                     disparity_range: tuple[float, float] = (3.0, 6.0), poses: PoseMix = TRAINING_VIEWPOINTS,
                     seed: int = 0) -> list[float]:
    """warp_ratio of `count` triplets rendered by `renderer` at `poses` of `scene` (default:
    its training viewpoints; PoseMix() for the default mix of training, jittered and
    interpolated poses), `height` pixels high at the frames' aspect ratio, uncropped, with a
    median disparity drawn in `disparity_range` pixels, photometric check off: the check of a
    NeRF fitted on a real capture (its triplets pass with ratios <= 0.3)."""
    f = scene.frames[0]
    config = TripletConfig(height=height, width=round(height * f.width / f.height), poses=poses,
                           disparity_range=disparity_range, focal_scale=(1.0, 1.0), random_crop=False,
                           max_warp_ratio=0.0)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        record, _reason = sample_triplet(renderer, scene, rng, config)
        if record is not None:
            out.append(warp_ratio(record))
    return out
