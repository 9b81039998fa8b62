"""A row of collinear views rendered once and cut into several triplets.

A row is ``2n + 1`` views sharing the sampled center camera's rotation and K; view k
(k = -n..n) is that camera moved by ``k * b`` along its own x axis (cam_from_world
``t_k = t - [k b, 0, 0]``), so any three views (k - m, k, k + m) are a rectified triplet of
baseline ``m * b`` centred on view k. A row of 3 views is the single (left, center, right)
triplet. Each view is the center of at most one cut, so no two triplets of a row share a
center image (they share side views): a row of 2n + 1 views gives up to 2n - 1 triplets
where separate triplets would need three views each.

Which cuts are kept (``plan_cuts``): cut (k, m) needs its spacing allowed by the baseline rule
(in disparity mode its median disparity ``m * d1``, d1 that of spacing 1, in
``disparity_range``; in paper mode ``m * b`` in ``baselines``) and both side cameras within
reach of the capture's cameras; the sampled pose's own triplet (0, 1) is kept as a single
triplet is (its baseline already capped by ``capped_baseline`` in disparity mode).

Units: baselines and camera centres in normalized scene units; OpenCV camera axes.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from factory.triplets.poses import camera_spacing


def row_poses(cam_from_world: np.ndarray, baseline: float, offsets) -> np.ndarray:
    """Center pose [3,4] -> [V,3,4] poses of the row views at `offsets` [V] (multiples of
    `baseline`, + = right): same rotation, centre moved by ``k * b`` along the camera's x axis
    (t = -R c, so t's x drops by k b)."""
    offsets = np.asarray(offsets, np.float64)
    poses = np.repeat(np.asarray(cam_from_world, np.float64)[None], len(offsets), axis=0)   # [V,3,4]
    poses[:, 0, 3] -= offsets * baseline
    return poses


def within_reach(points: np.ndarray, centers: np.ndarray, max_reach: float) -> np.ndarray:
    """Which camera centres `points` [P,3] lie within max_reach * camera_spacing of one of the
    training camera centres [N,3] -> bool [P] (all True when max_reach is 0: no cap)."""
    if not max_reach:
        return np.ones(len(points), bool)
    nearest = np.linalg.norm(points[:, None] - centers[None], axis=-1).min(axis=1)   # [P]
    return nearest <= max_reach * camera_spacing(centers)


def plan_cuts(n: int, allowed: np.ndarray, reachable: np.ndarray,
              pick: Callable[[list[int]], int]) -> list[tuple[int, int]]:
    """The triplets (k, m) cut from a row of 2n + 1 views: for each view k = -(n-1)..n-1 the
    spacings m <= n - |k| with ``allowed[m - 1]`` (the baseline rule) whose side views k - m and
    k + m are ``reachable[k +- m + n]``; `pick` chooses one spacing when several fit (a view
    with none is no center). View 0 always keeps spacing 1 (the sampled pose's own triplet)."""
    cuts = []
    for k in range(-(n - 1), n):
        spacings = [m for m in range(1, n - abs(k) + 1)
                    if allowed[m - 1] and reachable[k - m + n] and reachable[k + m + n]]
        if k == 0 and 1 not in spacings:
            spacings.insert(0, 1)
        if spacings:
            cuts.append((k, spacings[0] if len(spacings) == 1 else pick(spacings)))
    return cuts
