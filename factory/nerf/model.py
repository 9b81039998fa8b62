"""A scene's NeRF: radiance field + occupancy grid + its config and bounds, and the
checkpoint format ``SCENE/nerf/model.pt``: a plain dict (format, config as a plain dict, state
dict of tensors, near/far, steps) loadable with ``torch.load(weights_only=True)``."""
from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from torch import nn

from common.config import ConfigError, from_dict, to_dict
from factory.errors import FactoryError
from factory.nerf.config import NerfConfig
from factory.nerf.field import RadianceField
from factory.nerf.lifecycle import finished, interrupted, model_paths, read_report
from factory.nerf.occupancy import REFRESH_POINTS_PER_SIDE, OccupancyGrid
from factory.nerf.space import from_grid, ndc_from_grid, ndc_to_grid, to_grid
from factory.nerf.space_model import SECTION, unresolved

CHECKPOINT_FORMAT = "nsf-nerf/1"


class NerfModel(nn.Module):
    """The field, its occupancy grid and where world points land in the field's cube.
    near, far: the scene's z-depth bounds (scene units). ndc: with render.contraction "ndc",
    the reference (ref_from_world [3,4], scale [3]) of factory.nerf.space.ndc_frame (kept in
    the state dict, so a checkpoint carries it)."""

    def __init__(self, config: NerfConfig, near: float, far: float, ndc=None):
        super().__init__()
        left = unresolved(config)
        if left:
            raise FactoryError(f"{', '.join(f'{SECTION[key]}.{key}' for key in left)}: auto is decided per scene; fit the scene (nsf scene fit) or "
                               f"resolve it with factory.nerf.space_model.resolve_space")
        self.config = config
        self.near, self.far = float(near), float(far)
        self.field = RadianceField(config.encoder, config.mlp, config.render)
        self.grid = OccupancyGrid(config.occupancy)
        if config.render.contraction == "ndc":
            if ndc is None:
                raise FactoryError("render.contraction=ndc needs the capture's reference camera (factory.nerf.space.ndc_frame)")
            self.register_buffer("ndc_from_world", torch.as_tensor(ndc[0], dtype=torch.float32).clone())
            self.register_buffer("ndc_scale", torch.as_tensor(ndc[1], dtype=torch.float32).clone())

    def to_grid(self, x: torch.Tensor) -> torch.Tensor:
        """World points [...,3] (scene units) -> the field's grid coordinates [...,3]."""
        r = self.config.render
        if r.contraction == "ndc":
            return ndc_to_grid(x, self.ndc_from_world, self.ndc_scale)
        return to_grid(x, r.bound, r.contraction)

    def from_grid(self, g: torch.Tensor) -> torch.Tensor:
        """Grid coordinates [...,3] strictly inside the cube -> world points [...,3] (inverse of to_grid)."""
        r = self.config.render
        if r.contraction == "ndc":
            return ndc_from_grid(g, self.ndc_from_world, self.ndc_scale)
        return from_grid(g, r.bound, r.contraction)

    def render_step(self) -> float:
        """Typical metric distance between samples (scene units), for the occupancy threshold."""
        from factory.nerf.volume_render import far_bound
        r = self.config.render
        span = min(far_bound(self.far, r), 2 * r.bound) - self.near
        return max(span, 1e-3) / r.samples

    def update_grid(self, generator=None) -> float:
        return self.grid.update(self.field.density, self.render_step(), generator)

    def refresh_grid(self, points_per_side: int = REFRESH_POINTS_PER_SIDE, stop=None,
                     deadline: float | None = None) -> tuple[float, int]:
        return self.grid.refresh(self.field.density, self.render_step(), points_per_side, stop, deadline)


def checkpoint_path(scene_root: str | Path) -> Path:
    """The finished model's checkpoint (factory/nerf/lifecycle.py: a fit writes a candidate first)."""
    return model_paths(scene_root, "model")[0]


def save_checkpoint(model: NerfModel, path: Path, steps: int) -> Path:
    """Write the checkpoint to `path` atomically -> path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".pt.tmp")
    torch.save({"format": CHECKPOINT_FORMAT, "config": to_dict(model.config),
                "state": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                "near": model.near, "far": model.far, "steps": int(steps)}, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(scene_root: str | Path, device: str = "cpu", path: Path | None = None) -> tuple[NerfModel, str]:
    """The scene's finished model, or the checkpoint at `path` (a candidate: lifecycle.py) -> (model
    in eval mode on device, version = first 16 hex digits of the file's sha1). A model.pt whose
    fit.json is not "done" (an older version's interrupted fit) is refused."""
    if path is None and finished(scene_root) is None and read_report(scene_root, "model") is not None:
        raise FactoryError(f"{scene_root}: its NeRF is an unfinished fit from an older version; refit it with "
                           f"`nsf scene fit {Path(scene_root).name}`")
    path = checkpoint_path(scene_root) if path is None else path
    if not path.is_file():
        waiting = interrupted(scene_root)
        fix = (f"an interrupted fit ({waiting.summary()}) waits: `nsf scene fit {Path(scene_root).name} --resume`"
               if waiting else "run `nsf scene fit`")
        raise FactoryError(f"{scene_root}: no fitted NeRF ({path} missing); {fix}")
    blob = path.read_bytes()
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - any unpickling failure means a bad file
        raise FactoryError(f"{path}: unreadable NeRF checkpoint (damaged, or not written by `nsf scene fit`); "
                           f"refit with `nsf scene fit`") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise FactoryError(f"{path}: not an NS-Factory NeRF checkpoint; refit with `nsf scene fit`")
    try:
        config = from_dict(NerfConfig, ckpt["config"], source="its config")
    except ConfigError as e:                                       # keys or values this version does not know
        raise FactoryError(f"{path}: NeRF checkpoint from another NS-Factory version ({e}); refit with `nsf scene fit`") from None
    state = ckpt["state"]
    ndc = (state["ndc_from_world"], state["ndc_scale"]) if "ndc_scale" in state else None
    try:
        model = NerfModel(config, ckpt["near"], ckpt["far"], ndc)
        model.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError, FactoryError) as e:  # weights that do not fit their config
        first = str(e).strip().splitlines()
        raise FactoryError(f"{path}: its weights do not match its own config ({first[0][:160] if first else type(e).__name__}); "
                           f"the file is damaged or was edited: refit with `nsf scene fit`") from None
    return model.to(device).eval(), hashlib.sha1(blob).hexdigest()[:16]
