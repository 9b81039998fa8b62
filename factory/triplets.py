"""Stereo triplets rendered from a scene's renderer at sampled poses and baselines.

A triplet is three perfectly rectified views sharing one rotation: the center camera (a
sampled pose), the right camera (the center moved by +b along its own x axis, so
``t_right = t_center - [b, 0, 0]`` in cam_from_world terms) and the left camera (-b), plus the
center's disparity ``d = b * fx / z`` (pixels, z = z-depth of the center view) and its AO.
The right-image pixel of center pixel x is at ``x - d``, the left-image pixel at ``x + d``.

Everything is rendered directly at the learner's sample size (``height`` x ``width``): a
scale augmentation is a focal change and a crop a principal-point shift, so no pixel is
rendered that the learner would throw away.

Units: K and disparities in pixels of the rendered image; poses, baselines and depths in
normalized scene units; OpenCV camera axes (x right, y down, z forward).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import torch

from common.images import one_colour
from factory.scene import Scene

REJECT_NON_FINITE = "non_finite"
REJECT_LOW_AO = "low_ao"
REJECT_PHOTOMETRIC = "photometric"
REJECT_FLAT = "flat_image"          # a view all one colour (the buffer refuses those too)


@dataclass
class PoseMix:
    """Relative weights of the three pose sources (need not sum to 1)."""
    # the training viewpoints themselves (the paper)
    train: float = field(default=0.5, metadata={"range": "[0, inf)"})
    # training viewpoints perturbed by a small random motion
    jitter: float = field(default=0.25, metadata={"range": "[0, inf)"})
    # slerp + lerp between a training view and a neighbour
    interpolate: float = field(default=0.25, metadata={"range": "[0, inf)"})


@dataclass
class TripletConfig:
    """How poses and baselines are sampled and which triplets are kept.

    height, width: rendered size in pixels = the buffer's sample size.
    jitter_rotation_deg: a jittered pose turns by an angle uniform in [0, this] degrees about a
      random axis; jitter_translation: its centre moves by a length uniform in [0, this] scene
      units in a random direction.
    interpolate_neighbours: an interpolated pose lies between a training view and one of its
      this-many nearest training views (by camera centre), at a uniform fraction.
    baseline_mode: "paper" draws b from ``baselines`` (scene units); "disparity" draws a target
      median disparity uniform in ``disparity_range`` (pixels at the rendered size) and sets
      b = d_target * median(z) / fx from the center depth (rendered first).
    max_reach: in disparity mode b is then capped (capped_baseline) so that the left and the
      right camera each lie within this many of the capture's camera spacings (the median
      distance of a training camera to its nearest one) of some training camera: a NeRF's views
      beyond where the photos were taken are guesses whose labels its own views do not explain
      (fern's cameras span 0.2 scene units, and a 60 px target asked for b up to 0.2). 0: no cap.
    focal_scale: (lo, hi) with 1 <= lo <= hi; the frame is scaled by s_min * U(lo, hi), where
      s_min is the smallest scale at which the scaled frame covers height x width.
    random_crop: the height x width window is placed uniformly in the scaled frame (whole
      pixels); otherwise centred.
    ao_threshold, min_ao_fraction: the quality gate keeps a triplet only when all values are
      finite, no view is all one colour (an unfitted NeRF's; the buffer would refuse it), and
      at least ``min_ao_fraction`` of the center pixels have AO >= ``ao_threshold``.
    max_warp_ratio: and only when the side views, warped to the center by the rendered
      disparity, explain the center: on those pixels the error of the better warped side view
      is at most this fraction of the better unwarped one's (factory.consistency.warp_ratio;
      0, the default, = no such check).
    max_attempts: a worker gives up after this many rejected renders in a row.
    A field's ``range`` metadata is the interval of values the config loader accepts.
    """
    height: int = field(default=256, metadata={"range": "[1, inf)"})
    width: int = field(default=320, metadata={"range": "[1, inf)"})
    poses: PoseMix = field(default_factory=PoseMix)
    jitter_rotation_deg: float = field(default=3.0, metadata={"range": "[0, inf)"})
    jitter_translation: float = field(default=0.03, metadata={"range": "[0, inf)"})
    interpolate_neighbours: int = field(default=2, metadata={"range": "[1, inf)"})
    baseline_mode: Literal["paper", "disparity"] = "disparity"
    baselines: list[float] = field(default_factory=lambda: [0.5, 0.3, 0.1], metadata={"range": "(0, inf)"})
    disparity_range: tuple[float, float] = (2.0, 60.0)
    focal_scale: tuple[float, float] = (1.0, 1.25)
    random_crop: bool = True
    ao_threshold: float = field(default=0.5, metadata={"range": "[0, 1]"})
    min_ao_fraction: float = field(default=0.5, metadata={"range": "[0, 1]"})
    max_warp_ratio: float = field(default=0.0, metadata={"range": "[0, inf)"})
    max_reach: float = field(default=2.0, metadata={"range": "[0, inf)"})
    max_attempts: int = field(default=20, metadata={"range": "[1, inf)"})

    def __post_init__(self):
        checks = [
            (self.poses.train + self.poses.jitter + self.poses.interpolate > 0, "poses: weights must not all be 0"),
            (len(self.baselines) > 0, "baselines: need at least one"),
            (0 < self.disparity_range[0] <= self.disparity_range[1],
             f"disparity_range {list(self.disparity_range)}: need 0 < d_min <= d_max"),
            (1.0 <= self.focal_scale[0] <= self.focal_scale[1],
             f"focal_scale {list(self.focal_scale)}: need 1 <= lo <= hi"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


# -- poses ------------------------------------------------------------------------------------

def render_intrinsics(K_frame: np.ndarray, frame_width: int, frame_height: int,
                      rng: np.random.Generator, config: TripletConfig) -> np.ndarray:
    """A frame's K [3,3] -> K of a height x width window of the frame scaled by a random factor.

    Scale s = s_min * U(focal_scale) (focal and principal point times s), then the window's
    top-left corner (x0, y0) in whole pixels of the scaled frame shifts the principal point by
    (-x0, -y0)."""
    lo, hi = config.focal_scale
    s_min = max(config.width / frame_width, config.height / frame_height)
    s = s_min * rng.uniform(lo, hi)
    free_x = max(int(np.floor(s * frame_width - config.width + 1e-6)), 0)
    free_y = max(int(np.floor(s * frame_height - config.height + 1e-6)), 0)
    if config.random_crop:
        x0, y0 = int(rng.integers(0, free_x + 1)), int(rng.integers(0, free_y + 1))
    else:
        x0, y0 = free_x // 2, free_y // 2
    K = np.asarray(K_frame, np.float64).copy()
    K[:2] *= s
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def _compose(R: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Rotation [3,3] and camera centre [3] (world) -> cam_from_world [3,4]."""
    return np.concatenate([R, (-R @ center)[:, None]], axis=1)


def _rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, np.float64).reshape(3, 1))[0]


def jitter_pose(cam_from_world: np.ndarray, rng: np.random.Generator, rotation_deg: float,
                translation: float) -> np.ndarray:
    """Turn the camera by up to rotation_deg about a random axis and move its centre by up to
    ``translation`` scene units in a random direction -> cam_from_world [3,4]."""
    R, t = cam_from_world[:, :3], cam_from_world[:, 3]
    center = -R.T @ t
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    angle = np.deg2rad(rng.uniform(0.0, rotation_deg))
    dR = _rotvec_to_matrix(angle * axis / np.linalg.norm(axis))
    center = center + rng.uniform(0.0, translation) * direction / np.linalg.norm(direction)
    return _compose(dR @ R, center)


def interpolate_pose(pose_a: np.ndarray, pose_b: np.ndarray, alpha: float) -> np.ndarray:
    """Geodesic (slerp) rotation and linear camera-centre path from pose_a (alpha 0) to pose_b
    (alpha 1) -> cam_from_world [3,4]."""
    Ra, Rb = pose_a[:, :3], pose_b[:, :3]
    ca, cb = -Ra.T @ pose_a[:, 3], -Rb.T @ pose_b[:, 3]
    rel = cv2.Rodrigues(Rb @ Ra.T)[0]                     # [3,1] axis-angle from a to b
    R = _rotvec_to_matrix(alpha * rel) @ Ra
    return _compose(R, (1.0 - alpha) * ca + alpha * cb)


def sample_pose(scene: Scene, rng: np.random.Generator, config: TripletConfig) -> tuple[np.ndarray, np.ndarray]:
    """A random center camera -> (K [3,3] at height x width, cam_from_world [3,4]), float64.

    The pose is a training viewpoint, a jittered one or one interpolated towards a neighbour,
    with probabilities proportional to ``config.poses``; K is the frame's (of the first view
    for an interpolated pose) after the random scale and crop of ``render_intrinsics``."""
    mix = np.array([config.poses.train, config.poses.jitter, config.poses.interpolate], np.float64)
    kind = rng.choice(3, p=mix / mix.sum())
    i = int(rng.integers(len(scene.frames)))
    frame = scene.frames[i]
    pose = frame.cam_from_world
    if kind == 1:
        pose = jitter_pose(pose, rng, config.jitter_rotation_deg, config.jitter_translation)
    elif kind == 2 and len(scene.frames) > 1:
        centers = np.stack([f.camera_center for f in scene.frames])          # [N,3]
        dist = np.linalg.norm(centers - centers[i], axis=1)
        dist[i] = np.inf
        neighbours = np.argsort(dist)[:min(config.interpolate_neighbours, len(scene.frames) - 1)]
        j = int(rng.choice(neighbours))
        pose = interpolate_pose(pose, scene.frames[j].cam_from_world, float(rng.uniform()))
    K = render_intrinsics(frame.K, frame.width, frame.height, rng, config)
    return K, np.asarray(pose, np.float64)


# -- baselines --------------------------------------------------------------------------------

def sample_baseline(rng: np.random.Generator, config: TripletConfig, fx: float | None = None,
                    center_depth: torch.Tensor | None = None, center_ao: torch.Tensor | None = None) -> float:
    """Baseline b in scene units.

    "paper": one of ``config.baselines``. "disparity": a target median disparity d uniform in
    ``disparity_range`` (pixels) and b = d * median(z) / fx, the median over center pixels with
    AO >= ao_threshold (all pixels when none); needs fx (pixels) and the center depth [H,W]
    (and AO [H,W]) rendered at the same K."""
    if config.baseline_mode == "paper":
        return float(rng.choice(config.baselines))
    if fx is None or center_depth is None:
        raise ValueError("disparity-targeted baselines need fx and the rendered center depth")
    z = center_depth
    if center_ao is not None:
        covered = z[(center_ao >= config.ao_threshold) & (z > 0)]
        z = covered if covered.numel() else z
    z_median = float(z.median())
    d_target = rng.uniform(*config.disparity_range)
    return float(d_target * z_median / fx)


REACH_STEPS = 64       # capped_baseline tries b * (1 - k / REACH_STEPS), k = 0, 1, ...


def camera_spacing(centers: np.ndarray) -> float:
    """Median distance of a camera centre [N,3] to its nearest other one (scene units)."""
    gaps = np.linalg.norm(centers[:, None] - centers[None], axis=-1)          # [N,N]
    np.fill_diagonal(gaps, np.inf)
    return float(np.median(gaps.min(axis=1)))


def capped_baseline(baseline: float, cam_from_world: np.ndarray, centers: np.ndarray, max_reach: float) -> float:
    """The largest of b * (1 - k / REACH_STEPS) whose left and right camera centres (the center
    camera's moved by -b and +b along its x axis) each lie within max_reach * camera_spacing of
    one of the training camera centres [N,3]; the smallest of them when none does."""
    R, t = cam_from_world[:, :3], cam_from_world[:, 3]
    center = -R.T @ t
    b = baseline * (1 - np.arange(REACH_STEPS) / REACH_STEPS)                 # [S] candidates, largest first
    sides = center + np.array([-1.0, 1.0])[:, None, None] * b[None, :, None] * R[0]   # [2,S,3]
    nearest = np.linalg.norm(sides[:, :, None] - centers, axis=-1).min(axis=-1)        # [2,S]
    within = (nearest <= max_reach * camera_spacing(centers)).all(axis=0)               # [S]
    return float(b[np.argmax(within)] if within.any() else b[-1])


# -- rendering --------------------------------------------------------------------------------

CENTER = 1  # index of the center view in a (left, center, right) render


def stereo_poses(cam_from_world: np.ndarray, baseline: float) -> np.ndarray:
    """Center pose [3,4] -> [3,3,4] (left, center, right): same rotation, the left camera's
    centre moved by -b and the right's by +b along the center camera's x axis (t = -R c, so
    moving the centre by -b x_cam adds +b to t's x and the right's subtracts it)."""
    shift = np.array([baseline, 0.0, 0.0])
    poses = np.repeat(np.asarray(cam_from_world, np.float64)[None], 3, axis=0)   # [3,3,4]
    poses[0, :, 3] += shift
    poses[2, :, 3] -= shift
    return poses


def _render(renderer, K: np.ndarray, poses: np.ndarray, height: int, width: int) -> dict:
    """One render_views call of len(poses) views sharing K."""
    Ks = torch.as_tensor(np.repeat(np.asarray(K)[None], len(poses), axis=0), dtype=torch.float32)
    return renderer.render_views(Ks, torch.as_tensor(poses, dtype=torch.float32), height, width)


def render_stereo_views(renderer, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                        height: int, width: int, center: dict | None = None) -> dict:
    """Render (left, center, right) -> {"rgb" [3,H,W,3], "depth" [3,H,W], "ao" [3,H,W]} tensors.

    One render_views call of three views; when ``center`` (a one-view render at this K and
    pose, e.g. made to choose the baseline) is given, only left and right are rendered."""
    poses = stereo_poses(cam_from_world, baseline)
    if center is None:
        return _render(renderer, K, poses, height, width)
    sides = _render(renderer, K, poses[[0, 2]], height, width)   # left, right
    return {key: torch.cat([sides[key][:1], center[key].to(sides[key].device), sides[key][1:]])
            for key in ("rgb", "depth", "ao")}


def quality_reason(views: dict, config: TripletConfig) -> str | None:
    """The quality gate on a render dict of (left, center, right) views or of the center view
    alone (the center is the middle view either way): None to keep it, else the reason
    ``non_finite`` (a NaN/inf in rgb, depth or AO) or ``low_ao`` (fewer than min_ao_fraction
    of the center pixels with AO >= ao_threshold)."""
    if not all(bool(torch.isfinite(views[key]).all()) for key in ("rgb", "depth", "ao")):
        return REJECT_NON_FINITE
    center_ao = views["ao"][len(views["ao"]) // 2]
    covered = (center_ao >= config.ao_threshold).float().mean()
    if float(covered) < config.min_ao_fraction:
        return REJECT_LOW_AO
    return None


def _to_uint8(rgb: torch.Tensor) -> np.ndarray:
    return (rgb.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).cpu().numpy()


def triplet_record(views: dict, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                   scene: str, version: str, render_seconds: float) -> dict:
    """Rendered (left, center, right) views -> the triplet record of docs/interfaces.md.

    Disparity d = b * fx / z on the center view, float32 pixels; 0 where the depth is not
    positive (no surface)."""
    z = views["depth"][CENTER]
    disparity = torch.where(z > 0, baseline * float(K[0, 0]) / z.clamp_min(1e-12), torch.zeros_like(z))
    return {
        "left": _to_uint8(views["rgb"][0]),
        "center": _to_uint8(views["rgb"][CENTER]),
        "right": _to_uint8(views["rgb"][2]),
        "disparity": disparity.to(torch.float32).cpu().numpy(),
        "ao": views["ao"][CENTER].clamp(0.0, 1.0).to(torch.float16).cpu().numpy(),
        "meta": {"scene": scene, "baseline": float(baseline), "K": np.asarray(K, np.float64).tolist(),
                 "pose": np.asarray(cam_from_world, np.float64).tolist(), "nerf_version": str(version),
                 "render_seconds": float(render_seconds)},
    }


def render_triplet(renderer, K: np.ndarray, cam_from_world: np.ndarray, baseline: float,
                   height: int, width: int, scene: str = "") -> dict:
    """Render one triplet (one render_views call of three views) -> triplet record, ungated."""
    start = time.perf_counter()
    views = render_stereo_views(renderer, K, cam_from_world, baseline, height, width)
    return triplet_record(views, K, cam_from_world, baseline, scene, renderer.version,
                          time.perf_counter() - start)


def sample_triplet(renderer, scene: Scene, rng: np.random.Generator,
                   config: TripletConfig) -> tuple[dict | None, str | None]:
    """Sample a pose and baseline, render, gate -> (record, None) or (None, reject reason).

    In disparity mode the center is rendered first (its depth sets the baseline) and gated
    before the left and right views are rendered."""
    start = time.perf_counter()
    H, W = config.height, config.width
    K, pose = sample_pose(scene, rng, config)
    center = None
    if config.baseline_mode == "disparity":
        center = _render(renderer, K, pose[None], H, W)
        reason = quality_reason(center, config)
        if reason:
            return None, reason
        baseline = sample_baseline(rng, config, fx=float(K[0, 0]), center_depth=center["depth"][0],
                                   center_ao=center["ao"][0])
        if config.max_reach:
            baseline = capped_baseline(baseline, pose, np.stack([f.camera_center for f in scene.frames]),
                                       config.max_reach)
    else:
        baseline = sample_baseline(rng, config)
    views = render_stereo_views(renderer, K, pose, baseline, H, W, center=center)
    reason = quality_reason(views, config)
    if reason:
        return None, reason
    record = triplet_record(views, K, pose, baseline, scene.name, renderer.version, time.perf_counter() - start)
    if any(one_colour(record[view]) for view in ("left", "center", "right")):
        return None, REJECT_FLAT
    return (None, REJECT_PHOTOMETRIC) if photometric_reject(record, config) else (record, None)


def photometric_reject(record: dict, config: TripletConfig) -> bool:
    """True when the side views of the triplet, warped to the center by its disparity, do not
    explain the center (a warp ratio above max_warp_ratio on AO-confident pixels): a label
    that disagrees with its own views, e.g. a NeRF floater or a wrong depth."""
    if not config.max_warp_ratio:
        return False
    from factory.consistency import warp_ratio
    return warp_ratio(record, config.ao_threshold) > config.max_warp_ratio


TRAINING_VIEWPOINTS = PoseMix(train=1, jitter=0, interpolate=0)     # the paper's poses


def warp_ratio_check(renderer, scene, count: int = 3, height: int = 64,
                     disparity_range: tuple[float, float] = (3.0, 6.0), poses: PoseMix = TRAINING_VIEWPOINTS,
                     seed: int = 0) -> list[float]:
    """warp_ratio of `count` triplets rendered by `renderer` at `poses` of `scene` (default:
    its training viewpoints; PoseMix() for the default mix of training, jittered and
    interpolated poses), `height` pixels high at the frames' aspect ratio, uncropped, with a
    median disparity drawn in `disparity_range` pixels, photometric check off: the check of a
    NeRF fitted on a real capture (its triplets pass with ratios <= 0.3)."""
    from factory.consistency import warp_ratio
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
