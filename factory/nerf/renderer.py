"""NerfRenderer: a fitted scene NeRF behind the Renderer protocol of docs/interfaces.md."""
from __future__ import annotations

from pathlib import Path

import torch

from factory.nerf.model import NerfModel, load_checkpoint
from factory.nerf.volume_render import render_image


class NerfRenderer:
    """Renders views of a fitted NeRF. `version` is the checkpoint's content hash, so it
    changes with every fit."""

    def __init__(self, model: NerfModel, version: str, use_grid: bool = True):
        self.model = model
        self.version = version
        self.use_grid = use_grid
        self.device = next(model.parameters()).device

    def render_views(self, K, cam_from_world, height: int, width: int) -> dict:
        """K [V,3,3], cam_from_world [V,3,4] (pixels; scene units) -> float32 tensors on the
        model's device: rgb [V,H,W,3] in [0,1], depth [V,H,W] z-depth, ao [V,H,W] in [0,1],
        inverse_depth_std [V,H,W] (1 / scene units: the spread of 1 / z over each ray's weights)."""
        K = torch.as_tensor(K, dtype=torch.float32, device=self.device).reshape(-1, 3, 3)
        cfw = torch.as_tensor(cam_from_world, dtype=torch.float32, device=self.device).reshape(-1, 3, 4)
        views = [render_image(self.model, k, p, height, width, self.model.near, self.model.far, self.use_grid)
                 for k, p in zip(K, cfw)]
        return {key: torch.stack([v[key] for v in views]) for key in views[0]}


def load_nerf(scene_root: str | Path, device: str = "cpu") -> NerfRenderer:
    model, version = load_checkpoint(scene_root, device)
    return NerfRenderer(model, version)
