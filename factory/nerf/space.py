"""World space <-> the field's grid cube [-1,1]^3, and the spacing of samples along rays.

Without contraction, grid = x / bound (points outside the cube are empty space). With
contraction (mip-NeRF 360, in its L-inf form so it fills a cube): y = x / bound, and beyond the
unit cube y -> (2 - 1/|y|_inf) y/|y|_inf, then grid = y / 2; all of space lands in [-1,1]^3.
"""
from __future__ import annotations

import torch


def to_grid(x: torch.Tensor, bound: float, contraction: bool) -> torch.Tensor:
    """World points [...,3] (scene units) -> grid coordinates [...,3]."""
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
