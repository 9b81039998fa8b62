"""Per-image exposure while fitting: each training image's colours are the field's times a gain
plus a bias per channel, so that exposure differences between photos (auto-exposure, white
balance, clouds) need not be painted into the field as view-dependent colour.

Without it, a capture whose photos differ in brightness teaches the colour MLP a steep change of
colour with the view direction, and two renders a stereo baseline apart then differ in
brightness where nothing else differs: a side view comes out darker or brighter than its center
view, which its disparity cannot explain (measured on castle-P30: benchmarks/README.md).

The gains and biases are centred over the training images (log-gain and bias minus their means),
so the field keeps the images' average exposure: that is what renders, held-out views and
triplets get (gain 1, bias 0). Colours in [0, 1].
"""
from __future__ import annotations

import torch
from torch import nn


class Exposure(nn.Module):
    """Per-channel log-gain and bias of each of `n` training images, centred over them."""

    def __init__(self, n: int):
        super().__init__()
        self.log_gain = nn.Parameter(torch.zeros(n, 3))
        self.bias = nn.Parameter(torch.zeros(n, 3))

    def centred(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(gain [n,3], bias [n,3]) with mean log-gain 0 and mean bias 0."""
        return (self.log_gain - self.log_gain.mean(0)).exp(), self.bias - self.bias.mean(0)

    def forward(self, rgb: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        """rgb [n,3] rendered for rays of training images `image` [n] (indices into the n
        training images) -> [n,3] as those images saw it."""
        gain, bias = self.centred()
        return rgb * gain[image] + bias[image]

    def record(self) -> dict:
        """{"gain", "bias"}: per training image [n][3], rounded, for fit.json."""
        gain, bias = self.centred()
        return {"gain": gain.detach().cpu().numpy().round(4).tolist(),
                "bias": bias.detach().cpu().numpy().round(4).tolist()}
