"""The radiance field: encoder -> density MLP (sigma + geometry features) -> colour MLP with
the view direction encoded; plus the background model seen by rays that leave the field.

Inputs are grid coordinates in [-1,1]^3 (factory/nerf/space.py) and unit world directions.
Density is in 1/scene-units (a truncated exponential of the MLP output); colours in [0,1].
"""
from __future__ import annotations

import torch
from torch import nn

from factory.nerf.config import MlpConfig, RenderConfig
from factory.nerf.encoding import build_encoder


class _TruncExp(torch.autograd.Function):
    """exp(x) whose gradient is clamped (Instant-NGP), so large densities do not blow up."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        return grad * torch.exp(x.clamp(-15, 15))


def encode_direction(d: torch.Tensor, frequencies: int) -> torch.Tensor:
    """Unit directions [P,3] -> [P, 3 + 6*frequencies]: d, sin(2^k pi d), cos(2^k pi d)."""
    out = [d]
    for k in range(frequencies):
        out += [torch.sin(2 ** k * torch.pi * d), torch.cos(2 ** k * torch.pi * d)]
    return torch.cat(out, dim=-1)


class RadianceField(nn.Module):
    def __init__(self, encoder_cfg, cfg: MlpConfig, render_cfg: RenderConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = build_encoder(encoder_cfg)
        # ReLUs in place (autograd keeps what it needs: a Linear's backward reads its input, the
        # ReLU's its output): an inference batch then allocates one fewer [P, hidden] tensor per
        # layer, as costly as the layer's matrix product on CPU (benchmarks/README.md, "Triplet rendering on CPU")
        self.density_mlp = nn.Sequential(nn.Linear(self.encoder.out_dim, cfg.hidden), nn.ReLU(inplace=True),
                                         nn.Linear(cfg.hidden, 1 + cfg.geo_features))
        with torch.no_grad():
            self.density_mlp[-1].bias[0] = cfg.density_bias
        dir_dim = 3 + 6 * cfg.dir_frequencies
        view_dim = dir_dim if cfg.dir_frequencies > 0 else 0          # 0 frequencies: Lambertian colour
        self.color_mlp = nn.Sequential(nn.Linear(cfg.geo_features + view_dim, cfg.color_hidden),
                                       nn.ReLU(inplace=True),
                                       nn.Linear(cfg.color_hidden, cfg.color_hidden), nn.ReLU(inplace=True),
                                       nn.Linear(cfg.color_hidden, 3))
        self.background = render_cfg.background
        if self.background == "color":
            self.bg_color = nn.Parameter(torch.zeros(3))
        elif self.background == "dir":
            self.bg_mlp = nn.Sequential(nn.Linear(dir_dim, 32), nn.ReLU(inplace=True), nn.Linear(32, 3))

    def mlp_parameters(self):
        return [p for n, p in self.named_parameters() if not n.startswith("encoder.")]

    def geometry(self, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """g [P,3] grid coords -> (sigma [P] in 1/scene units, geometry features [P,geo])."""
        h = self.density_mlp(self.encoder(g))                         # [P,1+geo]
        return _TruncExp.apply(h[:, 0]), h[:, 1:]

    def density(self, g: torch.Tensor) -> torch.Tensor:
        """g [P,3] grid coords -> sigma [P] (1/scene units)."""
        return self.geometry(g)[0]

    def view_encoding(self, d: torch.Tensor) -> torch.Tensor:
        """Unit directions d [R,3] -> the colour MLP's view input [R, view_dim] (encode_direction;
        [R,0] with 0 frequencies). One per ray: the samples of a ray share it."""
        if self.cfg.dir_frequencies > 0:
            return encode_direction(d, self.cfg.dir_frequencies)
        return d[:, :0]

    def color(self, features: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        """Geometry features [P,geo] and view encodings [P,view_dim] (view_encoding of the unit
        directions) -> rgb [P,3] in [0,1]."""
        if view.shape[1]:
            features = torch.cat([features, view], -1)
        return torch.sigmoid(self.color_mlp(features))

    def forward(self, g: torch.Tensor, view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """g [P,3] grid coords, view [P,view_dim] view encodings -> (sigma [P], rgb [P,3])."""
        sigma, features = self.geometry(g)
        return sigma, self.color(features, view)

    def background_rgb(self, d: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Colour [R,3] of what lies beyond the field along unit directions d [R,3]; with
        background "random" and a generator (fitting) a uniform random colour per ray."""
        if self.background == "random" and generator is not None:
            return torch.rand(d.shape[0], 3, device=d.device, generator=generator)
        if self.background == "color":
            return torch.sigmoid(self.bg_color).expand(d.shape[0], 3)
        if self.background == "dir":
            return torch.sigmoid(self.bg_mlp(encode_direction(d, self.cfg.dir_frequencies)))
        value = 1.0 if self.background == "white" else 0.0
        return torch.full((d.shape[0], 3), value, device=d.device)
