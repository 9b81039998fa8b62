"""RAFT-Stereo (Lipson et al. 2021) predicting POSITIVE disparity.

Convention: the right-image pixel of left pixel x is at x - d with d >= 0 (docs/interfaces.md).
RAFT-Stereo's published network tracks a horizontal flow, which equals -d; here the sign is
handled once, inside: the state is the disparity d itself, correlation is looked up at x - d, and
every returned prediction is d in full-resolution pixels. Nothing downstream negates anything.

Forward pass: images (0..255) -> 2*(I/255)-1 -> feature encoder on both images (matching
features, 1/2**n_downsample) and context encoder on the left image (initial hidden states and
per-level GRU context); correlation pyramid; ``iters`` updates of d on the coarse grid, each
followed by convex upsampling of factor*d to full resolution.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from learner.errors import LearnerError
from learner.models.corr import CORR_KINDS
from learner.models.extractor import ContextEncoder, FeatureEncoder, SharedFeatureHead
from learner.models.freeze import FreezableBatchNorm
from learner.models.update import MultiLevelUpdate


@dataclass(frozen=True)
class RAFTStereoConfig:
    """Architecture and run-time options. Channel counts are per tensor; iters are GRU updates."""

    n_downsample: int = 2                 # correlation grid at 1/2**n_downsample (2 or 3)
    n_gru_layers: int = 3                 # GRU levels (1-3), each at half the previous resolution
    hidden_dim: int = 128                 # GRU hidden (= context) channels on every level
    encoder_dims: tuple[int, int, int] = (64, 96, 128)  # stem / residual stage channels
    feature_dim: int = 256                # matching feature channels (correlation divides by sqrt of it)
    motion_dim: int = 128                 # motion encoder output channels
    motion_width: int = 64                # motion encoder inner channels
    head_dim: int = 256                   # disparity / mask head inner channels
    corr_levels: int = 4
    corr_radius: int = 4
    corr: str = "all-pairs"               # "all-pairs" or "lean" (see corr.py)
    shared_backbone: bool = False         # realtime: matching features from the context trunk
    slow_fast_gru: bool = False           # extra passes of the coarse GRUs per update
    train_iters: int = 22
    test_iters: int = 32
    mixed_precision: bool = False         # bfloat16 autocast, only when the input is on CUDA
    channels_last: bool = False           # channels-last activations, only on CUDA

    def __post_init__(self):
        if self.corr not in CORR_KINDS:
            raise LearnerError(f"unknown corr {self.corr!r}: use one of {sorted(CORR_KINDS)}")


def convex_upsample(disp: torch.Tensor, mask: torch.Tensor, factor: int) -> torch.Tensor:
    """Coarse disparity [B,1,h,w] -> [B,1,h*f,w*f]: each fine pixel is a softmax-weighted mix of
    its coarse 3x3 neighbourhood (zero outside the image), values scaled by f to fine pixels."""
    b, _, h, w = disp.shape
    weights = mask.view(b, 9, factor, factor, h, w).softmax(dim=1)
    padded = F.pad(factor * disp, (1, 1, 1, 1))
    neighbours = torch.stack([padded[:, 0, i:i + h, j:j + w] for i in range(3) for j in range(3)], dim=1)
    up = (weights * neighbours.view(b, 9, 1, 1, h, w)).sum(dim=1)  # [B,f,f,h,w]
    return up.permute(0, 3, 1, 4, 2).reshape(b, 1, h * factor, w * factor)


class RAFTStereo(FreezableBatchNorm, nn.Module):
    """``model(left, right, iters=None)`` with [B,3,H,W] images in 0..255 -> list of [B,1,H,W] disparities.

    ``iters`` defaults to the config's train_iters in training mode and test_iters in eval mode;
    ``final_only=True`` upsamples and returns only the last prediction (inference). H and W must be
    multiples of 2**n_downsample (pad beforehand). ``freeze_bn()`` fixes BatchNorm statistics.
    """

    arch = "raft-stereo"

    def __init__(self, config: RAFTStereoConfig, config_name: str | None = None):
        super().__init__()
        self.config = config
        self.config_name = config_name
        c = config
        self.factor = 2 ** c.n_downsample
        self.cnet = ContextEncoder(c.encoder_dims, c.hidden_dim, c.n_gru_layers, c.n_downsample)
        if c.shared_backbone:
            self.fnet = SharedFeatureHead(c.encoder_dims[2], c.feature_dim)
        else:
            self.fnet = FeatureEncoder(c.encoder_dims, c.feature_dim, c.n_downsample)
        # Context -> the three gate biases (z, r, q) of each level's GRU, computed once per pair.
        self.context_gates = nn.ModuleList(
            nn.Conv2d(c.hidden_dim, 3 * c.hidden_dim, 3, padding=1) for _ in range(c.n_gru_layers))
        self.update = MultiLevelUpdate(c.n_gru_layers, c.hidden_dim, c.corr_levels * (2 * c.corr_radius + 1),
                                       c.motion_dim, c.head_dim, self.factor, c.motion_width)

    # -- forward ------------------------------------------------------------------------------
    @staticmethod
    def right_columns(disp: torch.Tensor) -> torch.Tensor:
        """Right-image column matching each left pixel: x - d ([B,1,h,w], coarse-grid pixels)."""
        w = disp.shape[-1]
        return torch.arange(w, device=disp.device, dtype=disp.dtype).view(1, 1, 1, w) - disp

    def _check(self, left: torch.Tensor, right: torch.Tensor) -> None:
        if left.dim() != 4 or left.shape[1] != 3 or left.shape != right.shape:
            raise LearnerError(f"stereo input must be two [B,3,H,W] images of one shape, got "
                               f"{tuple(left.shape)} and {tuple(right.shape)}")
        h, w = left.shape[-2:]
        if h % self.factor or w % self.factor:
            raise LearnerError(f"image size {w}x{h} (WIDTHxHEIGHT) is not a multiple of {self.factor}: pad the pair "
                               f"(e.g. to a multiple of 32) before calling the model")
        # the correlation pyramid halves the coarse grid's width per level: its last level needs a column
        narrowest = 2 ** self.config.n_downsample * 2 ** (self.config.corr_levels - 1)
        if w < narrowest:
            raise LearnerError(f"image width {w} px is too small for this network: its {self.config.corr_levels}-level "
                               f"correlation pyramid needs at least {narrowest} px; use a wider crop or input")

    def _encode(self, left: torch.Tensor, right: torch.Tensor):
        """Normalised images -> (fmap1, fmap2, hidden list, context-gate list)."""
        b = left.shape[0]
        pair = torch.cat([left, right], dim=0)  # [2B,3,H,W]
        if self.config.shared_backbone:
            trunk = self.cnet.trunk(pair)
            levels = self.cnet.levels(trunk[:b])
            fmap1, fmap2 = self.fnet(trunk).split(b)
        else:
            levels = self.cnet(left)
            fmap1, fmap2 = self.fnet(pair).split(b)
        hidden = [torch.tanh(h) for h, _ in levels]
        context = [tuple(conv(torch.relu(ctx)).chunk(3, dim=1)) for conv, (_, ctx) in zip(self.context_gates, levels)]
        return fmap1, fmap2, hidden, context

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None,
                final_only: bool = False) -> list[torch.Tensor]:
        self._check(left, right)
        c = self.config
        if iters is None:
            iters = c.train_iters if self.training else c.test_iters
        on_cuda = left.is_cuda
        amp = dict(device_type=left.device.type, dtype=torch.bfloat16, enabled=c.mixed_precision and on_cuda)
        left = 2 * (left / 255.0) - 1
        right = 2 * (right / 255.0) - 1
        if c.channels_last and on_cuda:
            left = left.contiguous(memory_format=torch.channels_last)
            right = right.contiguous(memory_format=torch.channels_last)
        with torch.autocast(**amp):
            fmap1, fmap2, hidden, context = self._encode(left, right)
        b, _, h, w = fmap1.shape
        corr = CORR_KINDS[c.corr](fmap1.float(), fmap2.float(), c.corr_levels, c.corr_radius)
        del fmap1, fmap2  # without autograd, only the lookup's own state stays alive
        disp = torch.zeros(b, 1, h, w, device=left.device)  # coarse-grid pixels
        predictions = []
        for it in range(iters):
            disp = disp.detach()  # as in RAFT: no gradient through earlier estimates' lookups
            features = corr(self.right_columns(disp))  # [B,levels*(2r+1),h,w], read at x - d
            with torch.autocast(**amp):
                if c.slow_fast_gru:
                    for lowest in range(c.n_gru_layers - 1, 0, -1):
                        hidden = self.update.coarse_levels(hidden, context, down_to=lowest)
                hidden, delta, mask = self.update(hidden, context, features, disp)
            disp = disp + delta.float()
            if final_only and it < iters - 1:
                continue
            predictions.append(convex_upsample(disp, mask.float(), self.factor))
        return predictions
