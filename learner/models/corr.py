"""1D correlation pyramids along image rows and their lookup (pure PyTorch, ONNX-exportable).

Correlation of left feature x1 with right feature x2 on the same row is <f1[x1], f2[x2]> / sqrt(C).
Level i of the pyramid averages pairs of right-image columns i times (width W2 / 2**i). A lookup
at right-image position p (coarse-grid pixels, p = x - d) reads, on every level, the 2r+1
correlations at p_i + k, k = -r..r, where p_i = (p + 0.5) / 2**i - 0.5 maps the position onto
the pooled level's column centres. Values between columns are linearly interpolated, and
columns outside the image count as zero correlation.

Two implementations with identical results:
- ``AllPairsCorr`` builds every level's [B, H, W1, W2/2**i] volume once (fast lookups; memory
  grows with W1 * W2).
- ``LeanCorr`` keeps only (pooled) feature maps and computes the few correlations each lookup
  needs: memory linear in the width, lookups much slower. Meant for inference on wide images
  (Middlebury F); under autograd it keeps every gathered tap for the backward pass.
Pooling correlation over right columns equals correlating with the pooled right features, and
interpolating correlation equals correlating with interpolated features, hence the agreement.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _taps(position: torch.Tensor, level: int, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer columns and interpolation weight of a lookup on pyramid level ``level``.

    position: [B,1,H,W1] right-image column on the finest grid. Returns idx [B,H,W1,2r+2] (the
    columns floor(p_i)-r .. floor(p_i)+r+1, possibly outside the image) and frac [B,H,W1,1].
    """
    p = (position[:, 0] + 0.5) / 2 ** level - 0.5  # [B,H,W1]
    base = torch.floor(p)
    frac = (p - base).unsqueeze(-1)
    offsets = torch.arange(-radius, radius + 2, device=p.device, dtype=p.dtype)
    return (base.unsqueeze(-1) + offsets).long(), frac


def _interpolate(values: torch.Tensor, frac: torch.Tensor) -> torch.Tensor:
    """[..., 2r+2] column values -> [..., 2r+1] values at the fractional positions between them."""
    return values[..., :-1] * (1 - frac) + values[..., 1:] * frac


class AllPairsCorr:
    """All-pairs correlation pyramid; call with positions [B,1,H,W1] -> [B, levels*(2r+1), H, W1]."""

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, levels: int = 4, radius: int = 4):
        # fmap1, fmap2: [B,C,H,W] float32
        b, c, h, w1 = fmap1.shape
        volume = torch.einsum("bchw,bchv->bhwv", fmap1, fmap2) / math.sqrt(c)  # [B,H,W1,W2]
        self.radius = radius
        self.pyramid = [volume]
        for _ in range(levels - 1):
            pooled = F.avg_pool2d(self.pyramid[-1].reshape(b * h, 1, w1, -1), (1, 2), (1, 2))
            self.pyramid.append(pooled.reshape(b, h, w1, -1))  # [B,H,W1,W2/2**i]

    def __call__(self, position: torch.Tensor) -> torch.Tensor:
        out = []
        for level, volume in enumerate(self.pyramid):
            idx, frac = _taps(position, level, self.radius)
            inside = (idx >= 0) & (idx < volume.shape[-1])
            values = volume.gather(-1, idx.clamp(0, volume.shape[-1] - 1)) * inside  # [B,H,W1,2r+2]
            out.append(_interpolate(values, frac))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2)  # [B,levels*(2r+1),H,W1]


class LeanCorr:
    """Correlation computed only at the looked-up columns; same call and output as ``AllPairsCorr``.

    Holds row-major copies of the features ([B,H,W,C], one C-vector per column) so each tap is a
    row gather of C-vectors and a dot product: its memory is ~2.9 feature maps whatever the width,
    against W1*W2*1.9 floats per row for the all-pairs volume (smaller once W1 > ~1.5*C).
    """

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, levels: int = 4, radius: int = 4):
        self.scale = 1.0 / math.sqrt(fmap1.shape[1])
        self.radius = radius
        self.fmap1 = fmap1.permute(0, 2, 3, 1).contiguous()  # [B,H,W1,C]
        pyramid = [fmap2]
        for _ in range(levels - 1):
            pyramid.append(F.avg_pool2d(pyramid[-1], (1, 2), (1, 2)))  # [B,C,H,W2/2**i]
        self.pyramid = [level.permute(0, 2, 3, 1).contiguous() for level in pyramid]  # [B,H,W2/2**i,C]

    def __call__(self, position: torch.Tensor) -> torch.Tensor:
        b, h, w1, c = self.fmap1.shape
        rows = torch.arange(b * h, device=position.device).view(b, h, 1)
        out = []
        for level, fmap2 in enumerate(self.pyramid):
            idx, frac = _taps(position, level, self.radius)
            width = fmap2.shape[2]
            flat = fmap2.reshape(b * h * width, c)
            taps = []
            for t in range(idx.shape[-1]):  # one feature-map-sized gather per tap
                col = idx[..., t]  # [B,H,W1]
                picked = flat.index_select(0, (rows * width + col.clamp(0, width - 1)).reshape(-1))
                dots = (self.fmap1 * picked.view(b, h, w1, c)).sum(-1)  # [B,H,W1]
                taps.append(dots * ((col >= 0) & (col < width)))
            out.append(_interpolate(torch.stack(taps, dim=-1) * self.scale, frac))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2)  # [B,levels*(2r+1),H,W1]


CORR_KINDS = {"all-pairs": AllPairsCorr, "lean": LeanCorr}
