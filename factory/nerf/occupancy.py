"""Occupancy grid over the field's cube [-1,1]^3: an EMA of the density per cell, refreshed
every few steps, so rendering evaluates the field only at samples inside occupied cells.

Each update decays every cell by `ema` (as Instant-NGP does) and takes the max with the
density at a jittered point of a random subset of cells, so early densities fade once the
field has carved out empty space. `refresh` (at the end of fitting) replaces the EMA by the
field's current maximum density over a lattice of points in every cell, the grid the renders
of a finished NeRF use; `refresh_points` sizes that lattice to a time budget from the rate the
updates measured.

A cell is occupied when its density would make one render step opaque beyond `threshold`:
sigma > -ln(1 - threshold) / step (step: the typical distance between samples, scene units),
or exceeds the grid's mean density when that is lower (as Instant-NGP does), so an early grid
never empties itself. Before the first update every cell is occupied.

`restrict` (the end of fitting, factory/nerf/visibility.py) empties the cells too few training
views see, and every later refresh keeps them empty; the saved grid carries it.
"""
from __future__ import annotations

import math
import time

import torch
from torch import nn

from factory.nerf.config import OccupancyConfig

REFRESH_POINTS_PER_SIDE = 3      # lattice points per cell side of a full refresh


class OccupancyGrid(nn.Module):
    def __init__(self, cfg: OccupancyConfig):
        super().__init__()
        self.cfg = cfg
        r = cfg.resolution
        self.register_buffer("density", torch.full((r, r, r), float("inf")))   # [X,Y,Z] EMA sigma
        self.register_buffer("sigma_threshold", torch.tensor(0.0))
        self.register_buffer("allowed", torch.ones(r ** 3, dtype=torch.bool), persistent=False)   # [X*Y*Z]
        self.cells_per_second: float | None = None                     # measured by the last update

    def restrict(self, allowed: torch.Tensor) -> float:
        """Empty every cell not in bool [r^3] `allowed` (flat order) now and after every later
        refresh -> the allowed fraction."""
        self.allowed.copy_(allowed.to(self.allowed.device))
        self.density.view(-1).masked_fill_(~self.allowed, 0.0)
        return float(self.allowed.float().mean())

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
        """Decay all cells, re-evaluate a random fraction of them at a jittered point each;
        returns the occupied fraction. density_fn: grid coords [P,3] -> sigma [P]."""
        start = time.perf_counter()
        r = self.cfg.resolution
        dev = self.density.device
        flat = self.density.view(-1)
        first = torch.isinf(flat).all()
        n = r ** 3 if first else max(1, int(self.cfg.cells_per_update * r ** 3))
        cells = torch.arange(r ** 3, device=dev) if first else torch.randint(r ** 3, (n,), device=dev, generator=generator)
        jitter = torch.rand(n, 3, device=dev, generator=generator)
        sigma = self._density_at(density_fn, cells, jitter)
        if first:
            flat.zero_()
        flat.mul_(self.cfg.ema)
        flat[cells] = torch.maximum(flat[cells], sigma)
        fraction = self._set_threshold(step_length)                    # (reads the grid: waits for the device)
        self.cells_per_second = n / max(time.perf_counter() - start, 1e-9)
        return fraction

    def refresh_points(self, seconds: float) -> int:
        """The most lattice points per cell side (up to a full refresh's) whose refresh takes
        at most `seconds` at the rate the last update measured; 0 when none does or no update
        ran yet."""
        if not self.cells_per_second:
            return 0
        cells = self.cfg.resolution ** 3
        return next((k for k in range(REFRESH_POINTS_PER_SIDE, 0, -1)
                     if k ** 3 * cells / self.cells_per_second <= seconds), 0)

    @torch.no_grad()
    def refresh(self, density_fn, step_length: float, points_per_side: int = REFRESH_POINTS_PER_SIDE,
                stop=None, deadline: float | None = None) -> tuple[float, int]:
        """Set every cell to the max density over a points_per_side^3 lattice of points in
        it (no EMA), the points nearest the cell centre first -> (occupied fraction, lattice
        points done). Past `deadline` (time.monotonic()) the points done so far, at least one,
        set the grid. Fewer points than a full refresh's only add density to the grid (max with
        it), so a refresh cut short or coarse never empties a cell training found occupied.
        When `stop` (an Event) is set between two points the grid is left as it was (0 done)."""
        r, k = self.cfg.resolution, points_per_side
        dev = self.density.device
        cells = torch.arange(r ** 3, device=dev)
        offsets = (torch.stack(torch.meshgrid(*[torch.arange(k, device=dev)] * 3, indexing="ij"), -1)
                   .view(-1, 3).float() + 0.5) / k                       # [k^3,3] in the unit cell
        offsets = offsets[(offsets - 0.5).norm(dim=1).argsort(stable=True)]
        best = torch.zeros(r ** 3, device=dev)
        done = 0
        for off in offsets:
            if stop is not None and stop.is_set():
                return float((self.density.view(-1) > self.sigma_threshold).float().mean()), 0
            if done and deadline is not None and time.monotonic() >= deadline:
                break
            best = torch.maximum(best, self._density_at(density_fn, cells, off.expand(r ** 3, 3)))
            done += 1
        if done < REFRESH_POINTS_PER_SIDE ** 3:
            best = torch.maximum(best, self.density.view(-1))
        self.density.view(-1).copy_(best.masked_fill_(~self.allowed, 0.0))
        return self._set_threshold(step_length), done

    def points_in_cells(self, cells: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """Grid coordinates [...,3] of the cell-local offsets [...,3] in [0,1) of flat cell
        indices [...] (broadcast: cells [n,1] with offsets [Q,3] give [n,Q,3])."""
        r = self.cfg.resolution
        ijk = torch.stack([cells // (r * r), cells // r % r, cells % r], -1).float()   # [...,3]
        return (ijk + offset) / r * 2 - 1

    def _density_at(self, density_fn, cells: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """sigma [n] at cell-local offsets [n,3] in [0,1) of flat cell indices [n]."""
        g = self.points_in_cells(cells, offset)
        return torch.cat([density_fn(part) for part in g.split(65536)])

    def _set_threshold(self, step_length: float) -> float:
        flat = self.density.view(-1)
        self.sigma_threshold.fill_(min(-math.log(1 - self.cfg.threshold) / step_length, float(flat.mean())))
        return float((flat > self.sigma_threshold).float().mean())
