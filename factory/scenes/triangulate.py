"""Sparse scene points from images whose cameras are known (no SfM): SIFT matches between each
view and its next NEIGHBOURS views, triangulated linearly, kept when in front of both cameras
and reprojecting within MAX_REPROJECTION_PX in both.

For importers whose source gives cameras but no points: `factory.scene.normalize` then centres
and scales the scene on its content and sets near/far from it, as for an SfM model. Cameras
are OpenCV (x right, y down, z forward, ``x_cam = R x_world + t``) with K in pixels of the
given images, pixel centres at ``u + 0.5``; points come back in the cameras' world units.

The importers keep the points (scene centre, scale, near/far); a NeRF fit with ``fit.depth``
also keeps which two views each point was triangulated from (factory/nerf/depth_prior.py).
"""
from __future__ import annotations

import cv2
import numpy as np

MAX_FEATURES = 4000            # SIFT features per image
RATIO = 0.75                   # Lowe's ratio test
NEIGHBOURS = 2                 # each view is matched with the next NEIGHBOURS views (capture order)
MAX_REPROJECTION_PX = 2.0


def _features(gray: np.ndarray, sift) -> tuple[np.ndarray, np.ndarray | None]:
    """-> (keypoints [F,2] in our pixel convention, descriptors [F,128] or None)."""
    keypoints, descriptors = sift.detectAndCompute(gray, None)
    xy = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2) + 0.5   # OpenCV centres at integers
    return xy, descriptors


def _project(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P [3,4], X [M,3] -> (pixels [M,2], z-depth [M]) for a P = K [R | t] with K[2] = (0, 0, 1)."""
    x = X @ P[:, :3].T + P[:, 3]                      # [M,3]
    return x[:, :2] / x[:, 2:3], x[:, 2]


def triangulate_views(grays: list[np.ndarray], K: np.ndarray, cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """grays: N greyscale uint8 images; K [N,3,3]; cam_from_world [N,3,4] -> (points [P,3],
    views [P,2]: the indices of the two views each point was triangulated from)."""
    sift = cv2.SIFT_create(nfeatures=MAX_FEATURES)
    feats = [_features(g, sift) for g in grays]
    P = np.einsum("nij,njk->nik", K, cam_from_world)                     # [N,3,4]
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    points, views = [], []
    for i in range(len(grays)):
        for j in range(i + 1, min(i + 1 + NEIGHBOURS, len(grays))):
            (xy_i, d_i), (xy_j, d_j) = feats[i], feats[j]
            if d_i is None or d_j is None or len(d_i) < 2 or len(d_j) < 2:
                continue
            pairs = [m[0] for m in matcher.knnMatch(d_i, d_j, k=2)
                     if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
            if not pairs:
                continue
            a = xy_i[[m.queryIdx for m in pairs]]                          # [M,2]
            b = xy_j[[m.trainIdx for m in pairs]]
            X = cv2.triangulatePoints(P[i], P[j], a.T, b.T)                # [4,M] homogeneous
            X = (X[:3] / X[3]).T                                           # [M,3]
            keep = np.isfinite(X).all(axis=1)
            for cam, obs in ((i, a), (j, b)):
                px, z = _project(P[cam], X)
                keep &= (z > 0) & (np.linalg.norm(px - obs, axis=1) < MAX_REPROJECTION_PX)
            points.append(X[keep])
            views.append(np.tile([i, j], (int(keep.sum()), 1)))
    if not points:
        return np.zeros((0, 3)), np.zeros((0, 2), np.int64)
    return np.concatenate(points), np.concatenate(views).astype(np.int64)
