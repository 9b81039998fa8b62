"""PSMNet (Chang & Chen 2018), stacked-hourglass variant, predicting POSITIVE disparity.

Convention as for RAFT-Stereo: the right-image pixel of left pixel x is at x - d. Pipeline:
images (0..255) -> I/255 (no ImageNet normalisation, as the NS paper trains it) -> shared
residual feature extractor with spatial pyramid pooling (32 channels, 1/4 resolution) -> concat
cost volume over d_max/4 disparities -> 3D convs and three stacked hourglasses, each giving a
cost [B, d_max/4, H/4, W/4] -> trilinear upsampling to [B, d_max, H, W] -> soft-argmin
(softmax-weighted mean disparity). Training returns the three hourglass outputs (last = final);
eval mode returns only the final one. H, W and d_max must be multiples of 16.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from learner.errors import LearnerError
from learner.models.freeze import FreezableBatchNorm


@dataclass(frozen=True)
class PSMNetConfig:
    max_disparity: int = 256   # d_max, full-resolution pixels (the NS paper's setting)

    def __post_init__(self):
        if self.max_disparity <= 0 or self.max_disparity % 16:
            raise LearnerError(f"PSMNet max_disparity {self.max_disparity} must be a positive multiple of 16")


def conv_bn(c_in: int, c_out: int, stride: int = 1, dilation: int = 1, kernel: int = 3) -> nn.Sequential:
    pad = dilation * (kernel // 2)
    return nn.Sequential(nn.Conv2d(c_in, c_out, kernel, stride, pad, dilation, bias=False), nn.BatchNorm2d(c_out))


def conv_bn_3d(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv3d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm3d(c_out))


class BasicBlock(nn.Module):
    """Two 3x3 conv+BN (``act()``, ReLU by default, between) plus a skip; no activation after the sum
    (as in PSMNet; CFNet uses the block with Mish)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1,
                 act: Callable[[], nn.Module] = partial(nn.ReLU, inplace=True)):
        super().__init__()
        self.body = nn.Sequential(conv_bn(c_in, c_out, stride, dilation), act(),
                                  conv_bn(c_out, c_out, 1, dilation))
        self.skip = nn.Identity() if stride == 1 and c_in == c_out else conv_bn(c_in, c_out, stride, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.skip(x)


def _blocks(c_in: int, c_out: int, n: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(BasicBlock(c_in, c_out, stride, dilation),
                         *(BasicBlock(c_out, c_out, 1, dilation) for _ in range(n - 1)))


class FeatureExtractor(nn.Module):
    """Image -> [B,32,H/4,W/4]: residual stages (the last two dilated) + spatial pyramid pooling."""

    POOLS = (64, 32, 16, 8)  # SPP window sides at 1/4 resolution (clipped to the map on small inputs)

    def __init__(self):
        super().__init__()
        self.stem = nn.Sequential(conv_bn(3, 32, 2), nn.ReLU(inplace=True), conv_bn(32, 32), nn.ReLU(inplace=True),
                                  conv_bn(32, 32), nn.ReLU(inplace=True))
        self.stage1 = _blocks(32, 32, 3)
        self.stage2 = _blocks(32, 64, 16, stride=2)
        self.stage3 = _blocks(64, 128, 3, dilation=2)
        self.stage4 = _blocks(128, 128, 3, dilation=4)
        self.branches = nn.ModuleList(nn.Sequential(conv_bn(128, 32, kernel=1), nn.ReLU(inplace=True))
                                      for _ in self.POOLS)
        self.fuse = nn.Sequential(conv_bn(64 + 128 + 32 * len(self.POOLS), 128), nn.ReLU(inplace=True),
                                  nn.Conv2d(128, 32, 1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mid = self.stage2(self.stage1(self.stem(x)))  # [B,64,H/4,W/4]
        deep = self.stage4(self.stage3(mid))  # [B,128,H/4,W/4]
        h, w = deep.shape[-2:]
        pooled = []
        for side, branch in zip(self.POOLS, self.branches):
            window = (min(side, h), min(side, w))
            y = branch(F.avg_pool2d(deep, window, window))
            pooled.append(F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False))
        return self.fuse(torch.cat([mid, deep, *pooled], dim=1))


class Hourglass(nn.Module):
    """3D encoder-decoder (down 2x twice, back up) with skips into and out of the previous hourglass."""

    def __init__(self, c: int):
        super().__init__()
        self.down1 = nn.Sequential(conv_bn_3d(c, 2 * c, 2), nn.ReLU(inplace=True))
        self.mid1 = conv_bn_3d(2 * c, 2 * c)
        self.down2 = nn.Sequential(conv_bn_3d(2 * c, 2 * c, 2), nn.ReLU(inplace=True))
        self.mid2 = nn.Sequential(conv_bn_3d(2 * c, 2 * c), nn.ReLU(inplace=True))
        self.up1 = nn.Sequential(nn.ConvTranspose3d(2 * c, 2 * c, 3, 2, 1, output_padding=1, bias=False),
                                 nn.BatchNorm3d(2 * c))
        self.up2 = nn.Sequential(nn.ConvTranspose3d(2 * c, c, 3, 2, 1, output_padding=1, bias=False),
                                 nn.BatchNorm3d(c))

    def forward(self, x, into_mid=None, into_up=None):
        """-> (output at x's size, mid, up) — both at 1/2 of x. ``into_mid`` (the previous hourglass's
        up) is added to mid; ``into_up`` (the first hourglass's mid) to up, else mid itself."""
        mid = self.mid1(self.down1(x))
        mid = torch.relu(mid if into_mid is None else mid + into_mid)
        up = self.up1(self.mid2(self.down2(mid)))
        up = torch.relu(up + (mid if into_up is None else into_up))
        return self.up2(up), mid, up


class PSMNet(FreezableBatchNorm, nn.Module):
    """``model(left, right, iters=None)`` -> list of [B,1,H,W] disparities; ``iters`` is accepted and
    ignored (the API is shared with RAFT-Stereo). ``freeze_bn()`` fixes BatchNorm statistics."""

    arch = "psmnet"

    def __init__(self, config: PSMNetConfig, config_name: str | None = None):
        super().__init__()
        self.config = config
        self.config_name = config_name
        self.factor = 16  # inputs must be multiples of this
        self.features = FeatureExtractor()
        self.entry = nn.Sequential(conv_bn_3d(64, 32), nn.ReLU(inplace=True), conv_bn_3d(32, 32),
                                   nn.ReLU(inplace=True))
        self.entry_res = nn.Sequential(conv_bn_3d(32, 32), nn.ReLU(inplace=True), conv_bn_3d(32, 32))
        self.hourglasses = nn.ModuleList(Hourglass(32) for _ in range(3))
        self.classifiers = nn.ModuleList(
            nn.Sequential(conv_bn_3d(32, 32), nn.ReLU(inplace=True), nn.Conv3d(32, 1, 3, 1, 1, bias=False))
            for _ in range(3))

    def _cost_volume(self, f_left: torch.Tensor, f_right: torch.Tensor) -> torch.Tensor:
        """[B,2C,D/4,h,w]: left features beside right features shifted right by d (zero where x < d).

        Levels with d >= w (wider than the feature map) stay zero."""
        b, c, h, w = f_left.shape
        volume = f_left.new_zeros(b, 2 * c, self.config.max_disparity // 4, h, w)
        for d in range(min(volume.shape[2], w)):
            volume[:, :c, d, :, d:] = f_left[..., d:]
            volume[:, c:, d, :, d:] = f_right[..., :w - d]
        return volume

    def _regress(self, cost: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Cost [B,1,D/4,h,w] -> soft-argmin disparity [B,1,H,W] over d_max full-resolution levels."""
        cost = F.interpolate(cost, size=(self.config.max_disparity, *size), mode="trilinear", align_corners=False)
        prob = cost.squeeze(1).softmax(dim=1)  # [B,D,H,W]
        levels = torch.arange(self.config.max_disparity, device=prob.device, dtype=prob.dtype).view(1, -1, 1, 1)
        return (prob * levels).sum(dim=1, keepdim=True)

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None,
                final_only: bool = False) -> list[torch.Tensor]:
        h, w = left.shape[-2:]
        if left.dim() != 4 or left.shape != right.shape or h % self.factor or w % self.factor:
            raise LearnerError(f"PSMNet needs two [B,3,H,W] images of one shape with H, W multiples of 16, "
                               f"got {tuple(left.shape)} and {tuple(right.shape)}: pad the pair")
        b = left.shape[0]
        f_left, f_right = self.features(torch.cat([left, right], dim=0) / 255.0).split(b)
        volume = self._cost_volume(f_left, f_right)
        x = self.entry(volume)
        x = self.entry_res(x) + x
        costs, out, first_mid, prev_up = [], x, None, None
        for i, (hourglass, classify) in enumerate(zip(self.hourglasses, self.classifiers)):
            y, mid, prev_up = hourglass(out, into_mid=prev_up, into_up=first_mid)
            first_mid = mid if i == 0 else first_mid  # later hourglasses all take the first one's mid
            out = y + x
            costs.append(classify(out) + (costs[-1] if costs else 0))  # [B,1,D/4,h,w], accumulated
        keep = costs if self.training and not final_only else costs[-1:]
        return [self._regress(cost, (h, w)) for cost in keep]
