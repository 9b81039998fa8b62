"""Where a triplet is rendered from: its intrinsics, its center pose (a training view, jittered
or interpolated) and its baseline, and the (left, center, right) poses around the center.

Units: K in pixels of the rendered image; poses, baselines and depths in normalized scene
units; OpenCV camera axes (x right, y down, z forward)."""
from __future__ import annotations

import cv2
import numpy as np
import torch

from factory.scene import Scene
from factory.triplets.config import TripletConfig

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
    d_target = rng.uniform(*config.disparity_range)
    return float(d_target * median_depth(center_depth, center_ao, config.ao_threshold) / fx)


def median_depth(depth: torch.Tensor, ao: torch.Tensor | None, ao_threshold: float) -> float:
    """Median z-depth [H,W] over the pixels with AO >= ao_threshold and a surface (all pixels
    when none, or when no AO is given): the depth a disparity target refers to."""
    if ao is not None:
        covered = depth[(ao >= ao_threshold) & (depth > 0)]
        depth = covered if covered.numel() else depth
    return float(depth.median())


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
