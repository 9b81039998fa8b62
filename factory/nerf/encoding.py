"""Spatial encoders of points in the grid cube [-1,1]^3 -> feature vectors [P,F].

- HashGrid: Instant-NGP multi-resolution hash encoding. Level l has resolution
  N_l = floor(base * b^l) with b = exp(ln(finest/base)/(levels-1)); a level whose (N_l+1)^3
  vertices fit the table is indexed densely, otherwise by the spatial hash
  (x*1 xor y*2654435761 xor z*805459861) mod T. Trilinear interpolation of the 8 corners.
- TensorVM: TensoRF's vector-matrix decomposition, features = concat over the three axes of
  plane_m(two coords) * line_m(third coord), sampled with grid_sample (bilinear); with
  vm=False it is a tri-plane (planes only). `resample` moves it to a finer grid (TensoRF's
  coarse-to-fine fitting: factory/nerf/fit.py).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from factory.nerf.config import EncoderConfig

_PRIMES = (1, 2654435761, 805459861)
_CORNERS = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])      # [8,3]


class HashGrid(nn.Module):
    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        self.levels, self.features = cfg.levels, cfg.features_per_level
        self.table_size = 2 ** cfg.log2_table_size
        growth = math.exp(math.log(cfg.finest_resolution / cfg.base_resolution) / max(cfg.levels - 1, 1))
        res = [int(math.floor(cfg.base_resolution * growth ** lvl)) for lvl in range(cfg.levels)]
        self.register_buffer("resolution", torch.tensor(res, dtype=torch.int64), persistent=False)
        self.register_buffer("dense", torch.tensor([(r + 1) ** 3 <= self.table_size for r in res]), persistent=False)
        self.table = nn.Parameter(torch.empty(cfg.levels, self.table_size, cfg.features_per_level).uniform_(-1e-4, 1e-4))
        self.register_buffer("corners", _CORNERS.clone(), persistent=False)
        self.register_buffer("primes", torch.tensor(_PRIMES, dtype=torch.int64), persistent=False)

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        """g [P,3] in [-1,1] -> [P, levels*features]."""
        x = ((g + 1) / 2).clamp(0, 1)                                   # [P,3] in [0,1]
        res = self.resolution.view(-1, 1, 1)                            # [L,1,1]
        pos = x.unsqueeze(0) * res                                      # [L,P,3]
        base = pos.floor().long()
        frac = pos - base                                               # [L,P,3]
        vert = base.unsqueeze(2) + self.corners                         # [L,P,8,3]
        side = (res + 1).unsqueeze(-1)                                  # [L,1,1,1]
        dense_idx = vert[..., 0] + side[..., 0] * (vert[..., 1] + side[..., 0] * vert[..., 2])
        hashed = (vert[..., 0] * self.primes[0]) ^ (vert[..., 1] * self.primes[1]) ^ (vert[..., 2] * self.primes[2])
        idx = torch.where(self.dense.view(-1, 1, 1), dense_idx, hashed) % self.table_size    # [L,P,8]
        w = torch.where(self.corners.bool(), frac.unsqueeze(2), 1 - frac.unsqueeze(2)).prod(-1)   # [L,P,8]
        offset = (torch.arange(self.levels, device=g.device) * self.table_size).view(-1, 1, 1)
        feats = self.table.view(-1, self.features)[(idx + offset).view(-1)]
        feats = feats.view(self.levels, -1, 8, self.features)           # [L,P,8,F]
        out = (feats * w.unsqueeze(-1)).sum(2)                          # [L,P,F]
        return out.permute(1, 0, 2).reshape(g.shape[0], self.out_dim)


class TensorVM(nn.Module):
    # plane axes (a, b) and the line axis c of each of the three modes
    _MODES = ((0, 1, 2), (0, 2, 1), (1, 2, 0))

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        r, c = cfg.resolution, cfg.components
        self.vm = cfg.vm
        self.components = c
        # [mode, C, R, R] stored channels-last, so grid_sample reads a point's C features from
        # one place, faster forward and backward (benchmarks/README.md, "Triplet rendering on CPU")
        self.planes = nn.Parameter((0.1 * torch.randn(3, c, r, r)).contiguous(memory_format=torch.channels_last))
        self.lines = nn.Parameter(0.1 * torch.randn(3, c, r, 1)) if cfg.vm else None

    @property
    def out_dim(self) -> int:
        return 3 * self.components

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        """g [P,3] in [-1,1] -> [P, 3*components]."""
        # grid_sample's grid is (x, y) = (width, height) coordinates.
        plane_xy = torch.stack([g[:, [a, b]] for a, b, _ in self._MODES]).unsqueeze(2)   # [3,P,1,2]
        feats = F.grid_sample(self.planes, plane_xy, mode="bilinear", align_corners=True)[..., 0]  # [3,C,P]
        if self.vm:
            line_xy = torch.stack([torch.stack([torch.zeros_like(g[:, c]), g[:, c]], -1)
                                   for _, _, c in self._MODES]).unsqueeze(2)             # [3,P,1,2]
            feats = feats * F.grid_sample(self.lines, line_xy, mode="bilinear", align_corners=True)[..., 0]
        return feats.permute(2, 0, 1).reshape(g.shape[0], self.out_dim)   # [P,3C]

    @property
    def resolution(self) -> int:
        return self.planes.shape[-1]

    @torch.no_grad()
    def resample(self, resolution: int) -> None:
        """Resample the planes and lines to `resolution` cells across (bilinear, corners kept).
        To a finer grid the field stays the same function of the grid coordinates, now with finer
        cells to fit; fitting also uses it once to start coarse from the random initialisation.
        The parameters are new objects: an optimizer holding the old ones must be given these."""
        planes = F.interpolate(self.planes.data, size=(resolution, resolution), mode="bilinear", align_corners=True)
        self.planes = nn.Parameter(planes.contiguous(memory_format=torch.channels_last))   # [3,C,R,R]
        if self.vm:
            self.lines = nn.Parameter(F.interpolate(self.lines.data, size=(resolution, 1), mode="bilinear",
                                                    align_corners=True))                   # [3,C,R,1]

    def total_variation(self) -> torch.Tensor:
        """Mean squared difference of neighbouring cells of the planes (both axes) and lines:
        TensoRF's smoothness prior, which spreads the depth of textured edges over weakly
        textured surfaces instead of letting them hold floaters."""
        p = self.planes
        tv = ((p[..., 1:, :] - p[..., :-1, :]) ** 2).mean() + ((p[..., 1:] - p[..., :-1]) ** 2).mean()
        if self.vm:
            tv = tv + ((self.lines[:, :, 1:] - self.lines[:, :, :-1]) ** 2).mean()
        return tv


def build_encoder(cfg: EncoderConfig) -> nn.Module:
    return HashGrid(cfg) if cfg.kind == "hash" else TensorVM(cfg)
