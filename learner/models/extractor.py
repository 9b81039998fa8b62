"""RAFT-Stereo's image encoders: a feature encoder for matching and a context encoder for the GRUs.

Both start with the same trunk: a 7x7 convolution to ``dims[0]`` channels, then three residual
stages of two blocks each (``dims[0] -> dims[1] -> dims[2]``). The trunk reduces resolution by
``2**n_downsample`` (n_downsample 2 -> 1/4, 3 -> 1/8): the first strides land on the later stages
and the stem only strides for n_downsample 3. Images enter already normalised to [-1, 1].
"""
from __future__ import annotations

import torch
from torch import nn


def norm_layer(kind: str, channels: int) -> nn.Module:
    """'instance' (no affine, as for matching features), 'batch' (context) or 'none'."""
    if kind == "instance":
        return nn.InstanceNorm2d(channels)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r}: use 'instance', 'batch' or 'none'")


class ResidualBlock(nn.Module):
    """Two 3x3 conv+norm+ReLU with a skip; the skip is a (strided) 1x1 conv+norm when the shape changes."""

    def __init__(self, c_in: int, c_out: int, norm: str, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), norm_layer(norm, c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1), norm_layer(norm, c_out), nn.ReLU(inplace=True),
        )
        self.skip = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.skip = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride), norm_layer(norm, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.skip(x) + self.body(x))


def stage(c_in: int, c_out: int, norm: str, stride: int) -> nn.Sequential:
    """Two residual blocks; the first one carries the stride and the channel change."""
    return nn.Sequential(ResidualBlock(c_in, c_out, norm, stride), ResidualBlock(c_out, c_out, norm, 1))


class Trunk(nn.Module):
    """Stem + three residual stages; output [B, dims[2], H / 2**n_downsample, W / 2**n_downsample]."""

    def __init__(self, dims: tuple[int, int, int], norm: str, n_downsample: int):
        super().__init__()
        if n_downsample not in (2, 3):
            raise ValueError(f"n_downsample must be 2 or 3, got {n_downsample}")
        c0, c1, c2 = dims
        self.stem = nn.Sequential(
            nn.Conv2d(3, c0, 7, stride=2 if n_downsample == 3 else 1, padding=3),
            norm_layer(norm, c0), nn.ReLU(inplace=True),
        )
        self.stages = nn.Sequential(stage(c0, c0, norm, 1), stage(c0, c1, norm, 2), stage(c1, c2, norm, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class FeatureEncoder(nn.Module):
    """Matching features: instance-normalised trunk + 1x1 conv to ``out_dim`` channels."""

    def __init__(self, dims: tuple[int, int, int], out_dim: int, n_downsample: int):
        super().__init__()
        self.trunk = Trunk(dims, "instance", n_downsample)
        self.head = nn.Conv2d(dims[2], out_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))


class SharedFeatureHead(nn.Module):
    """The realtime variant: matching features taken from the context trunk (one residual block + 3x3 conv)."""

    def __init__(self, c_in: int, out_dim: int):
        super().__init__()
        self.body = nn.Sequential(ResidualBlock(c_in, c_in, "instance"), nn.Conv2d(c_in, out_dim, 3, padding=1))

    def forward(self, trunk_features: torch.Tensor) -> torch.Tensor:
        return self.body(trunk_features)


class ContextEncoder(nn.Module):
    """Batch-normalised trunk, then one output per GRU level (level i at 1/2**(n_downsample+i)).

    Each level yields a pair (hidden, context) of ``hidden_dim`` channels: the hidden state's
    initial value (before tanh) and the context features (before ReLU) fed to every GRU step.
    Levels below the finest are reached by further stride-2 residual stages.
    """

    def __init__(self, dims: tuple[int, int, int], hidden_dim: int, n_levels: int, n_downsample: int):
        super().__init__()
        c = dims[2]
        self.trunk = Trunk(dims, "batch", n_downsample)
        self.down = nn.ModuleList(stage(c, c, "batch", 2) for _ in range(n_levels - 1))
        self.heads = nn.ModuleList(
            nn.ModuleList(self._head(c, hidden_dim, coarsest=(i == 2)) for _ in range(2)) for i in range(n_levels)
        )

    @staticmethod
    def _head(c: int, out_dim: int, coarsest: bool) -> nn.Module:
        conv = nn.Conv2d(c, out_dim, 3, padding=1)
        return conv if coarsest else nn.Sequential(ResidualBlock(c, c, "batch"), conv)

    def levels(self, trunk_features: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """[(hidden, context)] per level, finest first, from the trunk's output."""
        out = []
        x = trunk_features
        for i, heads in enumerate(self.heads):
            if i > 0:
                x = self.down[i - 1](x)
            out.append((heads[0](x), heads[1](x)))
        return out

    def forward(self, x: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return self.levels(self.trunk(x))
