"""CFNet (Shen, Dai & Rao, CVPR 2021): fused and cascade cost volumes, predicting POSITIVE disparity.

Convention as for PSMNet: the right-image pixel of left pixel x is at x - d; images (0..255) ->
I/255 (no ImageNet normalisation). A stage at scale 1/s works in that scale's pixels (full-resolution
disparity / s). Pipeline:

1. Features: a residual encoder down to 1/32 with pyramid pooling, a U-Net decoder back to 1/2,
   and per-scale heads: group-wise-correlation features (80 channels at 1/2, 160 at 1/4 and 1/8,
   320 at 1/16 and 1/32) and concatenation features (6 channels at 1/2, 12 elsewhere). Mish
   activations throughout.
2. Fused cost volume: at 1/8, 1/16 and 1/32 a volume over d_max/s levels holding 40 group-wise
   correlations beside the concatenated features; an encoder-decoder over the 1/8 volume joins the
   1/16 and 1/32 volumes at its two lower levels, a hourglass refines the result, and soft-argmin
   over the d_max/8 levels gives the first estimate d and its distribution's standard deviation u.
3. Cascade stages at 1/4 and then 1/2 (uncertainty estimation): the search range
   [d - (gamma+1) u - beta, d + (gamma+1) u + beta] of the previous stage (gamma, beta learnt per
   stage, starting at 0) is upsampled 2x (values doubled), widened symmetrically to at least N+1
   pixels, clipped to [0, d_max/s], and sampled at N+2 evenly spaced disparities (``samples``:
   N = 14 at 1/4, 10 at 1/2 by default). The stage's volume holds, per sample, the group-wise
   correlation and concatenation of the left features with the right features read at x - sample
   (linear interpolation, zero outside the image) plus the sample itself; 3D convs and two
   hourglasses give a cost per sample, and the softmax-weighted mean sample is the stage's
   disparity. Samples stay continuous, so gamma and beta are trained through the interpolation;
   d and u enter the range detached (no gradient flows back into the previous stage through it).
3D widths: ``channels`` c (32) at 1/8 and 1/4, 2c at 1/16 and 1/32, c/2 at 1/2.

Training returns one full-resolution disparity per stage (1/8, 1/4, 1/2 upsampled bilinearly,
last = final: the "halving" sequence weights 1/4, 1/2, 1); eval mode only the final one. H, W and
d_max must be multiples of 32.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from learner.errors import LearnerError
from learner.models.freeze import FreezableBatchNorm
from learner.models.psmnet import BasicBlock, conv_bn, conv_bn_3d

GROUPS = 40               # group-wise correlation groups (half at 1/2, where features are half as wide)
CONCAT = 12               # concatenation feature channels (half at 1/2)
CASCADE = (4, 2)          # scales 1/s of the cascade stages, coarse first


@dataclass(frozen=True)
class CFNetConfig:
    max_disparity: int = 256   # d_max, full-resolution pixels
    channels: int = 32         # 3D width c: 1/8 volume and 1/4 stage (2c at 1/16 and 1/32, c/2 at 1/2)
    samples: tuple[int, int] = (14, 10)  # interior disparity samples N of the 1/4 and 1/2 stages

    def __post_init__(self):
        if self.max_disparity <= 0 or self.max_disparity % 32:
            raise LearnerError(f"CFNet max_disparity {self.max_disparity} must be a positive multiple of 32")
        if self.channels <= 0 or self.channels % 2:
            raise LearnerError(f"CFNet channels {self.channels} must be a positive even number")
        if len(self.samples) != len(CASCADE) or any(n < 2 or (n + 2) % 4 for n in self.samples):
            raise LearnerError(f"CFNet samples {self.samples} must be {len(CASCADE)} counts N >= 2 with N + 2 a "
                               f"multiple of 4 (the hourglasses halve the sample axis twice), e.g. (14, 10)")


def conv_mish(c_in: int, c_out: int, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(*conv_bn(c_in, c_out, kernel=kernel), nn.Mish())


def conv_mish_3d(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(*conv_bn_3d(c_in, c_out, stride), nn.Mish())


def _head(c_in: int, c_mid: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(conv_mish(c_in, c_mid), nn.Conv2d(c_mid, c_out, 1, bias=False))


class PyramidPooling(nn.Module):
    """Sum of the map and four average-pooled, 1x1-convolved, upsampled copies of it (pooling grids
    from the map's shorter side down to 2x2 cells), halved, then Mish."""

    def __init__(self, c: int):
        super().__init__()
        self.branches = nn.ModuleList(conv_mish(c, c, kernel=1) for _ in range(4))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        out = x
        for i, branch in enumerate(self.branches):
            cells = max(2, min(h, w) - (min(h, w) - 2) * i // 3)  # min(h, w) .. 2 cells along the shorter side
            window = (max(1, h // cells), max(1, w // cells))
            pooled = branch(F.avg_pool2d(x, window, window))
            out = out + 0.25 * F.interpolate(pooled, size=(h, w), mode="bilinear", align_corners=False)
        return F.mish(out / 2)


class FeatureExtractor(nn.Module):
    """Image [B,3,H,W] -> {s: (group-wise features, concat features)} at s = 2, 4, 8, 16, 32 (1/s)."""

    ENCODER = (64, 128, 192, 256, 512)   # channels at 1/2 .. 1/32
    GWC = (80, 160, 160, 320, 320)
    CONCAT_MID = (32, 128, 128, 128, 128)

    def __init__(self):
        super().__init__()
        self.stem = nn.Sequential(*conv_bn(3, 32, 2), nn.Mish(), conv_mish(32, 32), conv_mish(32, 32))
        c_in = (32, *self.ENCODER[:-1])
        self.encoder = nn.ModuleList(BasicBlock(a, b, stride=1 if i == 0 else 2, act=nn.Mish)
                                     for i, (a, b) in enumerate(zip(c_in, self.ENCODER)))
        self.pooling = PyramidPooling(self.ENCODER[-1])
        # decoder step i: upsample level i+1 to level i, convolve, concat with the encoder's level i, fuse
        self.up = nn.ModuleList(nn.Sequential(nn.Upsample(scale_factor=2), conv_mish(b, a))
                                for a, b in zip(self.ENCODER[:-1], self.ENCODER[1:]))
        self.fuse = nn.ModuleList(conv_mish(2 * a, a) for a in self.ENCODER[:-1])
        self.gwc = nn.ModuleList(_head(c, g, g) for c, g in zip(self.ENCODER, self.GWC))
        self.concat = nn.ModuleList(_head(c, m, CONCAT // 2 if i == 0 else CONCAT)
                                    for i, (c, m) in enumerate(zip(self.ENCODER, self.CONCAT_MID)))

    def forward(self, x: torch.Tensor) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        levels = []
        x = self.stem(x)  # [B,32,H/2,W/2]
        for block in self.encoder:
            x = block(x)
            levels.append(x)  # [B,ENCODER[i],H/2^(i+1),W/2^(i+1)]
        decoded = [self.pooling(levels[-1])]
        for i in reversed(range(len(self.up))):
            decoded.insert(0, self.fuse[i](torch.cat([levels[i], self.up[i](decoded[0])], dim=1)))
        return {2 ** (i + 1): (gwc(y), concat(y))
                for i, (y, gwc, concat) in enumerate(zip(decoded, self.gwc, self.concat))}


def group_correlation(a: torch.Tensor, b: torch.Tensor, groups: int) -> torch.Tensor:
    """[B,C,...] x [B,C,...] -> [B,groups,...]: mean of a*b over each group of C/groups channels."""
    return (a * b).unflatten(1, (groups, -1)).mean(dim=2)


def fused_volume(left: tuple[torch.Tensor, torch.Tensor], right: tuple[torch.Tensor, torch.Tensor],
                 levels: int, groups: int) -> torch.Tensor:
    """[B, groups + 2*Cc, levels, h, w]: at level d, the group-wise correlation of left column x with
    right column x - d, then both concat features; zero where x < d (levels past the width all zero).
    left, right: (group-wise [B,Cg,h,w], concat [B,Cc,h,w]) features."""
    w = left[0].shape[-1]
    slices = []
    for d in range(levels):
        if d >= w:
            slices.append(torch.zeros_like(slices[0]))
            continue
        lg, lc = (F.pad(f[..., d:], (d, 0)) for f in left)       # left, zero where x < d
        rg, rc = (F.pad(f[..., :w - d], (d, 0)) for f in right)  # right column x - d at x
        slices.append(torch.cat([group_correlation(lg, rg, groups), lc, rc], dim=1))  # [B,G+2Cc,h,w]
    return torch.stack(slices, dim=2)


def read_right(right: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
    """Right features [B,C,h,w] read at column x - d for each disparity sample d [B,S,h,w] ->
    [B,C,S,h,w]: linear interpolation between columns, zero outside the image (gather only, as in
    corr.py, so the graph exports to ONNX)."""
    b, c, h, w = right.shape
    s = samples.shape[1]
    columns = torch.arange(w, device=samples.device, dtype=samples.dtype)
    position = columns - samples  # [B,S,h,w]
    base = torch.floor(position)
    frac = (position - base).unsqueeze(1)  # [B,1,S,h,w]
    source = right.unsqueeze(2).expand(b, c, s, h, w)
    out = torch.zeros_like(source)
    for offset, weight in ((0, 1 - frac), (1, frac)):
        col = (base + offset).long().unsqueeze(1)  # [B,1,S,h,w]
        inside = (col >= 0) & (col < w)
        taken = source.gather(4, col.clamp(0, w - 1).expand(b, c, s, h, w))
        out = out + taken * weight * inside
    return out


class Entry(nn.Module):
    """Volume -> c channels: two 3D conv+BN+Mish, then a residual pair of 3D conv+BN."""

    def __init__(self, c_in: int, c: int):
        super().__init__()
        self.first = nn.Sequential(conv_mish_3d(c_in, c), conv_mish_3d(c, c))
        self.res = nn.Sequential(conv_mish_3d(c, c), *conv_bn_3d(c, c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.first(x)
        return self.res(x) + x


class Hourglass(nn.Module):
    """3D encoder-decoder with c, 2c, 4c channels (stride 2 twice) and 1x1 conv+BN skips; the
    output has x's shape. With ``joins`` (channels of coarser volumes), the volume given for each
    level is concatenated after that level's stride-2 conv (the fusion of the fused cost volume)."""

    def __init__(self, c: int, joins: tuple[int, int] = (0, 0)):
        super().__init__()
        self.down, self.merge, self.mid = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for level, join in enumerate(joins):
            c_in, c_out = c * 2 ** level, c * 2 ** (level + 1)
            self.down.append(nn.Conv3d(c_in, c_out, 3, 2, 1, bias=False) if join else conv_mish_3d(c_in, c_out, 2))
            self.merge.append(conv_mish_3d(c_out + join, c_out) if join else nn.Identity())
            self.mid.append(conv_mish_3d(c_out, c_out))
        self.up = nn.ModuleList(
            nn.Sequential(nn.ConvTranspose3d(2 * c_out, c_out, 3, 2, 1, output_padding=1, bias=False),
                          nn.BatchNorm3d(c_out))
            for c_out in (2 * c, c))
        self.skip = nn.ModuleList(nn.Sequential(nn.Conv3d(k, k, 1, bias=False), nn.BatchNorm3d(k)) for k in (2 * c, c))

    def forward(self, x: torch.Tensor, *coarser: torch.Tensor) -> torch.Tensor:
        levels, y = [x], x
        for level, (down, merge, mid) in enumerate(zip(self.down, self.merge, self.mid)):
            y = down(y)
            if coarser:
                y = merge(torch.cat([y, coarser[level]], dim=1))
            y = mid(y)
            levels.append(y)  # [B, c*2^(level+1), D/2^(level+1), h/2^(level+1), w/2^(level+1)]
        for up, skip, finer in zip(self.up, self.skip, reversed(levels[:-1])):
            y = F.mish(up(y) + skip(finer))
        return y


def classifier(c: int) -> nn.Sequential:
    """c-channel volume -> cost [B,1,D,h,w]."""
    return nn.Sequential(conv_mish_3d(c, c), nn.Conv3d(c, 1, 3, 1, 1, bias=False))


def expectation(cost: torch.Tensor, samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cost [B,1,S,h,w] at disparities samples [B,S,h,w] (or [1,S,1,1]) -> (mean, standard
    deviation) [B,1,h,w] of the softmax distribution over the samples."""
    prob = cost.squeeze(1).softmax(dim=1)  # [B,S,h,w]
    mean = (prob * samples).sum(dim=1, keepdim=True)
    var = (prob * (samples - mean.detach()) ** 2).sum(dim=1, keepdim=True)
    return mean, var.clamp(min=0).sqrt()


class CascadeStage(nn.Module):
    """One uncertainty-guided stage at 1/scale with ``n`` interior samples (N+2 in the volume)."""

    def __init__(self, scale: int, n: int, groups: int, c_concat: int, c: int):
        super().__init__()
        self.scale, self.n, self.groups = scale, n, groups
        self.gamma = nn.Parameter(torch.zeros(1))  # range half-width (gamma + 1) u + beta
        self.beta = nn.Parameter(torch.zeros(1))
        self.entry = Entry(groups + 2 * c_concat + 1, c)
        self.hourglasses = nn.ModuleList(Hourglass(c) for _ in range(2))
        self.classify = classifier(c)

    def samples(self, disparity: torch.Tensor, spread: torch.Tensor, max_disparity: float) -> torch.Tensor:
        """Previous stage's disparity and standard deviation [B,1,h/2,w/2] (its own pixels) ->
        N+2 evenly spaced samples [B,N+2,h,w] over the search range at this stage's scale."""
        half = (self.gamma + 1) * spread.detach() + self.beta
        bounds = torch.cat([disparity.detach() - half, disparity.detach() + half], dim=1)  # [B,2,h/2,w/2]
        size = (2 * bounds.shape[-2], 2 * bounds.shape[-1])
        low, high = (2 * F.interpolate(bounds, size=size, mode="bilinear", align_corners=True)).split(1, dim=1)
        widen = (self.n + 1 - (high - low)).clamp(min=0) / 2
        low = (low - widen).clamp(0, max_disparity)
        high = (high + widen).clamp(0, max_disparity)
        steps = torch.arange(self.n + 2, device=low.device, dtype=low.dtype).view(1, -1, 1, 1) / (self.n + 1)
        return low + (high - low) * steps

    def forward(self, left: tuple[torch.Tensor, torch.Tensor], right: tuple[torch.Tensor, torch.Tensor],
                disparity: torch.Tensor, spread: torch.Tensor, max_disparity: float):
        """-> (disparity, standard deviation) [B,1,h,w] in this stage's pixels."""
        samples = self.samples(disparity, spread, max_disparity)  # [B,S,h,w]
        s = samples.shape[1]
        (lg, lc), (rg, rc) = left, right
        volume = torch.cat([group_correlation(lg.unsqueeze(2), read_right(rg, samples), self.groups),
                            lc.unsqueeze(2).expand(-1, -1, s, -1, -1), read_right(rc, samples),
                            samples.unsqueeze(1)], dim=1)  # [B, G + 2Cc + 1, S, h, w]
        x = self.entry(volume)
        for hourglass in self.hourglasses:
            x = hourglass(x)
        return expectation(self.classify(x), samples)


class CFNet(FreezableBatchNorm, nn.Module):
    """``model(left, right, iters=None)`` -> list of [B,1,H,W] disparities; ``iters`` is accepted and
    ignored (the API is shared with RAFT-Stereo). ``freeze_bn()`` fixes BatchNorm statistics."""

    arch = "cfnet"

    def __init__(self, config: CFNetConfig, config_name: str | None = None):
        super().__init__()
        self.config = config
        self.config_name = config_name
        self.factor = 32  # inputs must be multiples of this
        self.features = FeatureExtractor()
        c, c_in = config.channels, GROUPS + 2 * CONCAT
        self.entries = nn.ModuleDict({"8": Entry(c_in, c), "16": Entry(c_in, 2 * c), "32": Entry(c_in, 2 * c)})
        self.fuse = Hourglass(c, joins=(2 * c, 2 * c))
        self.refine = Hourglass(c)
        self.classify = classifier(c)
        self.stages = nn.ModuleList(
            CascadeStage(s, n, GROUPS // 2, CONCAT // 2, c // 2) if s == 2 else CascadeStage(s, n, GROUPS, CONCAT, c)
            for s, n in zip(CASCADE, config.samples))

    def _fused(self, f_left: dict, f_right: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (disparity, standard deviation) [B,1,H/8,W/8] in 1/8-scale pixels, over d_max/8 levels."""
        costs = [self.entries[str(s)](fused_volume(f_left[s], f_right[s], self.config.max_disparity // s, GROUPS))
                 for s in (8, 16, 32)]  # [B,32|64|64, d_max/s, H/s, W/s]
        x = self.refine(self.fuse(*costs))
        levels = torch.arange(self.config.max_disparity // 8, device=x.device, dtype=x.dtype).view(1, -1, 1, 1)
        return expectation(self.classify(x), levels)

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None,
                final_only: bool = False) -> list[torch.Tensor]:
        h, w = left.shape[-2:]
        if left.dim() != 4 or left.shape != right.shape or h % self.factor or w % self.factor:
            raise LearnerError(f"CFNet needs two [B,3,H,W] images of one shape with H, W multiples of 32, "
                               f"got {tuple(left.shape)} and {tuple(right.shape)}: pad the pair")
        b = left.shape[0]
        features = self.features(torch.cat([left, right], dim=0) / 255.0)
        f_left = {s: tuple(f[:b] for f in pair) for s, pair in features.items()}
        f_right = {s: tuple(f[b:] for f in pair) for s, pair in features.items()}
        disparity, spread = self._fused(f_left, f_right)
        outputs = [(disparity, 8)]
        for stage in self.stages:
            disparity, spread = stage(f_left[stage.scale], f_right[stage.scale], disparity, spread,
                                      self.config.max_disparity / stage.scale)
            outputs.append((disparity, stage.scale))
        keep = outputs if self.training and not final_only else outputs[-1:]
        return [F.interpolate(d * s, size=(h, w), mode="bilinear", align_corners=True) for d, s in keep]
