"""RAFT-Stereo's recurrent update: motion encoder, multi-level ConvGRUs, disparity and mask heads.

Level 0 is the finest GRU (the correlation grid, 1/2**n_downsample); level i runs at half the
resolution of level i-1. Information flows both ways between neighbours: a GRU receives its
finer neighbour's hidden state average-pooled down and its coarser neighbour's hidden state
bilinearly upsampled. Only level 0 sees the motion features and drives the heads.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvGRU(nn.Module):
    """Convolutional GRU whose gates also receive per-level context terms (cz, cr, cq)."""

    def __init__(self, hidden_dim: int, input_dim: int):
        super().__init__()
        self.convz = nn.Conv2d(hidden_dim + input_dim, hidden_dim, 3, padding=1)
        self.convr = nn.Conv2d(hidden_dim + input_dim, hidden_dim, 3, padding=1)
        self.convq = nn.Conv2d(hidden_dim + input_dim, hidden_dim, 3, padding=1)

    def forward(self, h: torch.Tensor, context: tuple[torch.Tensor, ...], *inputs: torch.Tensor) -> torch.Tensor:
        cz, cr, cq = context
        x = torch.cat(inputs, dim=1)
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q


class MotionEncoder(nn.Module):
    """Correlation features + current disparity -> ``out_dim`` channels (the disparity is appended last)."""

    def __init__(self, corr_channels: int, out_dim: int, width: int = 64):
        super().__init__()
        self.corr = nn.Sequential(nn.Conv2d(corr_channels, width, 1), nn.ReLU(inplace=True),
                                  nn.Conv2d(width, width, 3, padding=1), nn.ReLU(inplace=True))
        self.disp = nn.Sequential(nn.Conv2d(1, width, 7, padding=3), nn.ReLU(inplace=True),
                                  nn.Conv2d(width, width, 3, padding=1), nn.ReLU(inplace=True))
        self.fuse = nn.Sequential(nn.Conv2d(2 * width, out_dim - 1, 3, padding=1), nn.ReLU(inplace=True))

    def forward(self, corr: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
        fused = self.fuse(torch.cat([self.corr(corr), self.disp(disparity)], dim=1))
        return torch.cat([fused, disparity], dim=1)  # [B,out_dim,H,W]


def pool2x(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def resize_to(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=True)


class MultiLevelUpdate(nn.Module):
    """One refinement step over 1-3 GRU levels.

    Heads (on level 0's hidden state): a disparity update [B,1,h,w] in coarse-grid pixels and a
    convex-upsampling mask [B, 9*factor**2, h, w], scaled by 0.25 as in RAFT.
    """

    def __init__(self, n_levels: int, hidden_dim: int, corr_channels: int, motion_dim: int,
                 head_dim: int, factor: int, motion_width: int = 64):
        super().__init__()
        if n_levels not in (1, 2, 3):
            raise ValueError(f"n_gru_layers must be 1, 2 or 3, got {n_levels}")
        self.n_levels = n_levels
        self.motion = MotionEncoder(corr_channels, motion_dim, motion_width)
        grus = [ConvGRU(hidden_dim, motion_dim + hidden_dim * (n_levels > 1))]
        for level in range(1, n_levels):
            grus.append(ConvGRU(hidden_dim, hidden_dim * (1 + (level + 1 < n_levels))))
        self.grus = nn.ModuleList(grus)
        self.disp_head = nn.Sequential(nn.Conv2d(hidden_dim, head_dim, 3, padding=1), nn.ReLU(inplace=True),
                                       nn.Conv2d(head_dim, 1, 3, padding=1))
        self.mask_head = nn.Sequential(nn.Conv2d(hidden_dim, head_dim, 3, padding=1), nn.ReLU(inplace=True),
                                       nn.Conv2d(head_dim, 9 * factor ** 2, 1))

    def coarse_levels(self, hidden: list[torch.Tensor], context: list[tuple[torch.Tensor, ...]],
                      down_to: int = 1) -> list[torch.Tensor]:
        """Update levels n-1 .. ``down_to``, coarse to fine (the slow-fast GRU runs extra such passes)."""
        hidden = list(hidden)
        for level in range(self.n_levels - 1, down_to - 1, -1):
            inputs = [pool2x(hidden[level - 1])]
            if level + 1 < self.n_levels:
                inputs.append(resize_to(hidden[level + 1], hidden[level]))
            hidden[level] = self.grus[level](hidden[level], context[level], *inputs)
        return hidden

    def forward(self, hidden: list[torch.Tensor], context: list[tuple[torch.Tensor, ...]],
                corr: torch.Tensor, disparity: torch.Tensor):
        """Full step: coarse levels, then level 0 with motion features -> (hidden, delta, mask)."""
        hidden = self.coarse_levels(hidden, context)
        inputs = [self.motion(corr, disparity)]
        if self.n_levels > 1:
            inputs.append(resize_to(hidden[1], hidden[0]))
        hidden[0] = self.grus[0](hidden[0], context[0], *inputs)
        return hidden, self.disp_head(hidden[0]), 0.25 * self.mask_head(hidden[0])
