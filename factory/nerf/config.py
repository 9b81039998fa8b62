"""NeRF configuration: typed dataclasses loaded from ``configs/nerf-<preset>.yaml``.

Units: lengths in normalized scene units (factory/scene.py), steps and counts are plain ints.
Override any key at the CLI with ``--set section.key=value`` (e.g. ``encoder.kind=hash``).
"""
from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as _field
from typing import Literal


@dataclass
class EncoderConfig:
    kind: Literal["hash", "tensorf"] = "tensorf"
    # multi-resolution hash grid (Instant-NGP)
    levels: int = 16
    features_per_level: int = 2
    log2_table_size: int = 19
    base_resolution: int = 16
    finest_resolution: int = 2048
    # tensorial encoder: VM (planes x lines, TensoRF) or tri-plane (planes only)
    resolution: int = 128            # grid side (cells across the field's cube)
    components: int = 16             # feature channels per plane
    vm: bool = True                  # False: tri-plane features


@dataclass
class FieldConfig:
    hidden: int = 64                 # density MLP width
    geo_features: int = 15           # features passed from the density MLP to the colour MLP
    color_hidden: int = 64           # colour MLP width
    dir_frequencies: int = 4         # sin/cos frequencies of the view direction (0: colour ignores the view)
    density_bias: float = -1.0       # initial log-density: untrained space starts below the occupancy threshold


@dataclass
class OccupancyConfig:
    enabled: bool = True
    resolution: int = 64             # cells per side over the field's cube
    threshold: float = 0.01          # a cell is occupied when its opacity over one render step exceeds this
    update_every: int = 16           # training steps between updates
    warmup_steps: int = 64           # first update after this many steps (all samples evaluated before)
    ema: float = 0.95                # decay of the cell density (max(decayed, new))
    cells_per_update: float = 0.25   # fraction of the cells re-evaluated per update


@dataclass
class RenderConfig:
    bound: float = 1.0               # half side of the cube the field covers (scene units)
    samples: int = 256               # samples per ray between near and far when fitting (padded layout)
    render_samples: int = 0          # samples per ray when rendering images (0: same as samples)
    contraction: bool = False        # mip-NeRF 360 style (L-inf) contraction of space beyond `bound`
    unbounded_far: float = 1000.0    # far z-depth when contraction is on (scene units)
    # what rays see beyond the field: a fixed colour, a learned colour, a learned environment
    # (MLP of the direction), or "random": a random colour per ray while fitting (black when
    # rendering), which forces opaque surfaces in closed or fully observed scenes
    background: Literal["black", "white", "random", "color", "dir"] = "random"
    chunk: int = 16384               # rays per chunk when rendering images


@dataclass
class FitConfig:
    steps: int = 2000
    max_seconds: float = 0.0         # stop once fitting took this long (0: off); the lr schedule follows
                                     # whichever of steps and seconds runs out first
    batch_rays: int = 2048           # rays per step to start with
    samples_per_batch: int = 131072  # target of evaluated samples per step (adapts the ray count)
    max_batch_rays: int = 16384
    lr: float = 0.02                 # encoder learning rate
    mlp_lr: float = 0.005
    lr_decay: float = 0.1            # final / initial learning rate (exponential schedule)
    pixel_jitter: bool = True        # rays through a random point of their pixel (False: the centre)
    loss: Literal["l2", "huber"] = "l2"
    huber_delta: float = 0.1
    distortion: float = 0.01         # weight of mip-NeRF 360's distortion loss (0: off)
    distortion_from: float = 0.0     # fraction of the budget after which the distortion loss applies:
                                     # on from the start it pulls far surfaces towards the cameras
                                     # before they form; late, it only sharpens formed surfaces
    tv: float = 0.0                  # weight of the tensorial encoder's total variation (0: off)
    heldout_every: int = 8           # every 8th image (0, 8, 16, ...) is held out; 0: none
    eval_every: int = 0              # steps between held-out PSNR checks during fitting (0: only at the end)
    log_every: int = 25
    seed: int = 0


@dataclass
class NerfConfig:
    preset: str = "custom"
    encoder: EncoderConfig = _field(default_factory=EncoderConfig)
    field: FieldConfig = _field(default_factory=FieldConfig)
    occupancy: OccupancyConfig = _field(default_factory=OccupancyConfig)
    render: RenderConfig = _field(default_factory=RenderConfig)
    fit: FitConfig = _field(default_factory=FitConfig)


# Overrides of any preset for real captures (unbounded, with a sky or far background): contract
# space beyond the unit cube and learn an environment colour per direction.
CAPTURE_OVERRIDES = ("render.contraction=true", "render.bound=1.0", "render.background=dir")


def config_from_dict(data: dict) -> NerfConfig:
    """Rebuild a NerfConfig from ``dataclasses.asdict`` output (as stored in a checkpoint)."""
    sections = {"encoder": EncoderConfig, "field": FieldConfig, "occupancy": OccupancyConfig,
                "render": RenderConfig, "fit": FitConfig}
    return NerfConfig(preset=data.get("preset", "custom"),
                      **{k: cls(**data.get(k, {})) for k, cls in sections.items()})
