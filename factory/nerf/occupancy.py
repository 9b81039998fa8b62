"""Occupancy grid over the field's cube [-1,1]^3: an EMA of the density per cell, refreshed
every few steps, so rendering evaluates the field only at samples inside occupied cells.

A cell is occupied when its density would make one render step opaque beyond `threshold`:
sigma > -ln(1 - threshold) / step (step: the typical distance between samples, scene units),
or exceeds the grid's mean density when that is lower (as Instant-NGP does), so an early grid
never empties itself. Before the first update every cell is occupied.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from factory.nerf.config import OccupancyConfig


class OccupancyGrid(nn.Module):
    def __init__(self, cfg: OccupancyConfig):
        super().__init__()
        self.cfg = cfg
        r = cfg.resolution
        self.register_buffer("density", torch.full((r, r, r), float("inf")))   # [X,Y,Z] EMA sigma
        self.register_buffer("sigma_threshold", torch.tensor(0.0))

    def cell_index(self, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid coords [...,3] -> (flat cell index [...], inside-the-cube mask [...])."""
        r = self.cfg.resolution
        ijk = ((g + 1) / 2 * r).floor().long()
        inside = ((ijk >= 0) & (ijk < r)).all(-1)
        ijk = ijk.clamp(0, r - 1)
        return (ijk[..., 0] * r + ijk[..., 1]) * r + ijk[..., 2], inside

    def occupied(self, g: torch.Tensor) -> torch.Tensor:
        """Bool [...]: sample inside the cube and in an occupied cell."""
        idx, inside = self.cell_index(g)
        return inside & (self.density.view(-1)[idx] > self.sigma_threshold)

    @torch.no_grad()
    def update(self, density_fn, step_length: float, generator: torch.Generator | None = None) -> float:
        """Re-evaluate a random fraction of the cells at a jittered point each; returns the
        occupied fraction. density_fn: grid coords [P,3] -> sigma [P]."""
        r = self.cfg.resolution
        dev = self.density.device
        flat = self.density.view(-1)
        first = torch.isinf(flat).all()
        n = r ** 3 if first else max(1, int(self.cfg.cells_per_update * r ** 3))
        cells = torch.arange(r ** 3, device=dev) if first else torch.randint(r ** 3, (n,), device=dev, generator=generator)
        ijk = torch.stack([cells // (r * r), cells // r % r, cells % r], -1).float()   # [n,3]
        jitter = torch.rand(n, 3, device=dev, generator=generator)
        g = (ijk + jitter) / r * 2 - 1
        sigma = torch.cat([density_fn(part) for part in g.split(65536)])
        old = torch.where(torch.isinf(flat[cells]), torch.zeros_like(sigma), flat[cells])
        flat[cells] = torch.maximum(old * self.cfg.ema, sigma)
        if first:
            flat[torch.isinf(flat)] = 0.0
        self.sigma_threshold.fill_(min(-math.log(1 - self.cfg.threshold) / step_length, float(flat.mean())))
        return float((flat > self.sigma_threshold).float().mean())
