"""World space <-> the field's grid cube [-1,1]^3, and the spacing of samples along rays.

Three space models (``render.contraction``):
- false (bounded): grid = x / bound; points outside the cube are empty space.
- true (mip-NeRF 360's contraction, in its L-inf form so it fills a cube): y = x / bound, and
  beyond the unit cube y -> (2 - 1/|y|_inf) y/|y|_inf, then grid = y / 2; all of space lands in
  [-1,1]^3.
- "ndc" (forward-facing captures, as NeRF does for LLFF): normalized device coordinates of a
  reference camera (the capture's mean camera, OpenCV axes, z forward). With (X, Y, Z) a point
  in that camera's frame, grid = (X/Z * sx, Y/Z * sy, 1 - 2 n / Z): x and y are image-plane
  positions scaled so that every training camera's view lands inside the cube, z runs from -1
  at the near plane Z = n to 1 at infinity, linear in disparity 1/Z. So the grid's cells are
  spread over what the cameras see, fine near them and coarse far away; points behind the near
  plane or beside every view are outside the cube (empty space).
"""
from __future__ import annotations

import numpy as np
import torch

NDC_MARGIN = 1.1       # the image-plane extent of the training views, widened for nearby poses


def to_grid(x: torch.Tensor, bound: float, contraction: bool) -> torch.Tensor:
    """World points [...,3] (scene units) -> grid coordinates [...,3] (bounded or contracted)."""
    y = x / bound
    if not contraction:
        return y
    n = y.abs().amax(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.where(n > 1, (2 - 1 / n) * y / n, y) / 2


def from_grid(g: torch.Tensor, bound: float, contraction: bool) -> torch.Tensor:
    """Inverse of to_grid (grid points strictly inside the cube)."""
    if not contraction:
        return g * bound
    y = g * 2
    n = y.abs().amax(dim=-1, keepdim=True).clamp_min(1e-9)
    scale = torch.where(n > 1, 1 / (n * (2 - n).clamp_min(1e-6)), torch.ones_like(n))
    return y * scale * bound


def ndc_to_grid(x: torch.Tensor, ref_from_world: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """World points [...,3] -> NDC grid coordinates [...,3]. ref_from_world [3,4] (the
    reference camera, x_ref = R x + t), scale [3] = (sx, sy, n). Points at Z <= 0 land far
    outside the cube."""
    p = x @ ref_from_world[:, :3].T + ref_from_world[:, 3]            # [...,3] reference frame
    z = p[..., 2:].clamp_min(1e-9)                                     # [...,1]
    return torch.cat([p[..., :2] / z * scale[:2], 1 - 2 * scale[2] / z], -1)


def ndc_from_grid(g: torch.Tensor, ref_from_world: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Inverse of ndc_to_grid (grid z < 1)."""
    z = 2 * scale[2] / (1 - g[..., 2:])                                # [...,1]
    p = torch.cat([g[..., :2] / scale[:2] * z, z], -1)
    return (p - ref_from_world[:, 3]) @ ref_from_world[:, :3]         # R^T (p - t)


def ndc_frame(cam_from_world: np.ndarray, K: np.ndarray, hw: np.ndarray, near: float,
              far: float) -> tuple[np.ndarray, np.ndarray]:
    """The NDC reference of a forward-facing capture -> (ref_from_world [3,4], scale [3] =
    (sx, sy, n)). cam_from_world [N,3,4], K [N,3,3], hw [N,2] (height, width) of the training
    views; near, far: the scene's z-depth bounds. The reference camera sits at the mean camera
    centre looking along the mean viewing direction (its y axis the mean down direction); its
    near plane n is the smallest reference depth Z of any training view's border rays at the
    scene's near z-depth (at least 0.1 near), and sx, sy make the tangents X/Z, Y/Z of those
    border rays (at z-depths from near to beyond far, and at infinity) fit in
    [-1/NDC_MARGIN, 1/NDC_MARGIN]."""
    cfw = np.asarray(cam_from_world, np.float64)
    R, t = cfw[:, :, :3], cfw[:, :, 3]
    centers = -np.einsum("nji,nj->ni", R, t)                           # [N,3]
    z = R[:, 2].sum(0)
    z /= np.linalg.norm(z)
    x = np.cross(R[:, 1].sum(0), z)
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z])                             # rows: the reference axes
    center = centers.mean(0)
    ref = np.concatenate([rot, (-rot @ center)[:, None]], 1)           # [3,4]
    points, directions = [], []
    edge = np.linspace(0, 1, 9)                                        # 9 points along each image border
    for k in range(len(cfw)):
        h, w = hw[k]
        u = np.concatenate([edge * w, edge * w, np.zeros(9), np.full(9, w)])
        v = np.concatenate([np.zeros(9), np.full(9, h), edge * h, edge * h])
        rays = np.linalg.solve(K[k], np.stack([u, v, np.ones_like(u)]))    # [3,36] camera z = 1
        world = R[k].T @ rays                                          # directions, world frame
        points += [rot @ (centers[k][:, None] + depth * world - center[:, None])   # [3,36] reference frame
                   for depth in (near, 2 * near, 0.5 * (near + far), far, 4 * far)]
        directions.append(rot @ world)                                 # directions at infinity
    points, directions = np.concatenate(points, 1), np.concatenate(directions, 1)
    n = max(float(points[2].min()), 0.1 * near)                  # every view's near depth lies beyond it
    points = points[:, points[2] >= n]
    tangents = np.concatenate([points[:2] / points[2:], directions[:2] / np.maximum(directions[2:], 1e-9)], 1)
    extent = np.abs(tangents).max(1) * NDC_MARGIN                      # [2] largest |X/Z|, |Y/Z|
    return ref.astype(np.float32), np.array([1 / extent[0], 1 / extent[1], n], np.float32)


def knee_of(contraction, bound: float, near: float) -> float | None:
    """The depth where the sample spacing turns from linear to disparity-like: the bound of
    contracted space, the near plane of NDC (all samples linear in disparity), none when
    bounded."""
    if contraction == "ndc":
        return near
    return bound if contraction else None


def spacing(t: torch.Tensor, knee: float | None) -> torch.Tensor:
    """Sample spacing s(t): linear up to `knee`, then like disparity (knee * (2 - knee/t)).
    knee None: s = t (uniform samples in z-depth)."""
    if knee is None:
        return t
    return torch.where(t < knee, t, knee * (2 - knee / t.clamp_min(1e-9)))


def inverse_spacing(s: torch.Tensor, knee: float | None) -> torch.Tensor:
    if knee is None:
        return s
    return torch.where(s < knee, s, knee * knee / (2 * knee - s).clamp_min(1e-9))
