"""NeRF configuration: typed dataclasses loaded from ``configs/nerf-<preset>.yaml``.

Units: lengths in normalized scene units (factory/scene.py), steps and counts are plain ints.
Override any key at the CLI with ``--set section.key=value`` (e.g. ``encoder.kind=hash``).
A field's ``range`` metadata is the interval of values the config loader accepts (nsf.config).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class EncoderConfig:
    kind: Literal["hash", "tensorf"] = "tensorf"
    # multi-resolution hash grid (Instant-NGP)
    levels: int = field(default=16, metadata={"range": "[1, inf)"})
    features_per_level: int = field(default=2, metadata={"range": "[1, inf)"})
    log2_table_size: int = field(default=19, metadata={"range": "[1, 30]"})
    base_resolution: int = field(default=16, metadata={"range": "[1, inf)"})
    finest_resolution: int = field(default=2048, metadata={"range": "[1, inf)"})
    # tensorial encoder: VM (planes x lines, TensoRF) or tri-plane (planes only);
    # resolution: grid side (cells across the field's cube); "auto": chosen at fit time from
    # the scene's capture kind (factory.nerf.space_model), finer for inward captures
    resolution: int | Literal["auto"] = field(default=128, metadata={"range": "[1, inf)"})
    components: int = field(default=16, metadata={"range": "[1, inf)"})  # feature channels per plane
    vm: bool = True                  # False: tri-plane features


@dataclass
class MlpConfig:
    """The MLPs after the encoder (factory/nerf/field.py): density, then colour from the view."""
    hidden: int = field(default=64, metadata={"range": "[1, inf)"})  # density MLP width
    geo_features: int = 15           # features passed from the density MLP to the colour MLP
    color_hidden: int = field(default=64, metadata={"range": "[1, inf)"})  # colour MLP width
    # sin/cos frequencies of the view direction (0: colour ignores the view)
    dir_frequencies: int = field(default=4, metadata={"range": "[0, inf)"})
    density_bias: float = -1.0       # initial log-density: untrained space starts below the occupancy threshold


@dataclass
class OccupancyConfig:
    enabled: bool = True
    # cells per side over the field's cube
    resolution: int = field(default=64, metadata={"range": "[1, inf)"})
    # a cell is occupied when its opacity over one render step exceeds this
    threshold: float = field(default=0.01, metadata={"range": "[0, 1)"})
    update_every: int = field(default=16, metadata={"range": "[1, inf)"})  # training steps between updates
    # first update after this many steps (all samples evaluated before)
    warmup_steps: int = field(default=64, metadata={"range": "[0, inf)"})
    # decay of the cell density (max(decayed, new))
    ema: float = field(default=0.95, metadata={"range": "[0, 1]"})
    # fraction of the cells re-evaluated per update
    cells_per_update: float = field(default=0.25, metadata={"range": "(0, 1]"})
    # a finished fit empties the cells fewer than this many training views see (factory/nerf/visibility.py:
    # density that fewer photos constrain is a floater's; it costs held-out PSNR where a capture has
    # few views, see benchmarks/README.md); 0: none
    min_views: int = field(default=0, metadata={"range": "[0, inf)"})


@dataclass
class RenderConfig:
    # half side of the cube the field covers (scene units); "auto" here, in contraction and in
    # background: chosen at fit time from the scene's capture kind (factory.nerf.space_model)
    bound: float | Literal["auto"] = field(default="auto", metadata={"range": "(0, inf)"})
    # samples per ray between near and far when fitting (padded layout)
    samples: int = field(default=256, metadata={"range": "[1, inf)"})
    # samples per ray when rendering images (0: same as samples)
    render_samples: int = field(default=0, metadata={"range": "[0, inf)"})
    # space model (factory/nerf/space.py): false bounded by `bound`; true mip-NeRF 360 style
    # (L-inf) contraction beyond `bound`; "ndc" a forward-facing capture's normalized device
    # coordinates (its mean camera's; `bound` then only sizes the occupancy threshold's step)
    contraction: bool | Literal["auto", "ndc"] = "auto"
    # far z-depth when contraction is on or ndc (scene units)
    unbounded_far: float = field(default=1000.0, metadata={"range": "(0, inf)"})
    # what rays see beyond the field: a fixed colour, a learned colour, a learned environment
    # (MLP of the direction), or "random": a random colour per ray while fitting (black when
    # rendering), which forces opaque surfaces in closed or fully observed scenes
    background: Literal["auto", "black", "white", "random", "color", "dir"] = "auto"
    chunk: int = field(default=16384, metadata={"range": "[1, inf)"})  # rays per chunk when rendering images


@dataclass
class FitConfig:
    steps: int = field(default=2000, metadata={"range": "[1, inf)"})
    # wall-clock budget of the whole fit (0: none): loading, fitting, the occupancy grid's refresh
    # and the held-out PSNR; the lr schedule follows whichever of steps and fitting time runs out first
    max_seconds: float = field(default=0.0, metadata={"range": "[0, inf)"})
    # share of max_seconds kept after fitting for the grid refresh and the held-out PSNR, both sized
    # to fit it (fewer lattice points per cell, a random sample of the held-out pixels)
    finish_share: float = field(default=0.1, metadata={"range": "[0, 1)"})
    # a fit whose time budget ends before this many steps (or `steps`, if fewer) is left unfinished
    # (status "interrupted" during "budget", resume.pt kept), not done: a starved machine can spend
    # the budget loading, and a model of a handful of steps renders noise
    min_steps: int = field(default=20, metadata={"range": "[1, inf)"})
    batch_rays: int = field(default=2048, metadata={"range": "[1, inf)"})  # rays per step to start with
    # target of evaluated samples per step (adapts the ray count)
    samples_per_batch: int = field(default=131072, metadata={"range": "[1, inf)"})
    max_batch_rays: int = field(default=16384, metadata={"range": "[1, inf)"})
    lr: float = field(default=0.02, metadata={"range": "(0, inf)"})  # encoder learning rate
    mlp_lr: float = field(default=0.005, metadata={"range": "(0, inf)"})
    # final / initial learning rate (exponential schedule)
    lr_decay: float = field(default=0.1, metadata={"range": "(0, inf)"})
    pixel_jitter: bool = True        # rays through a random point of their pixel (False: the centre)
    loss: Literal["l2", "huber"] = "l2"
    huber_delta: float = field(default=0.1, metadata={"range": "(0, inf)"})
    # weight of mip-NeRF 360's distortion loss (0: off; "auto": from the scene's capture kind,
    # factory.nerf.space_model)
    distortion: float | Literal["auto"] = field(default=0.01, metadata={"range": "[0, inf)"})
    # fraction of the budget after which the distortion loss applies:
    # on from the start it pulls far surfaces towards the cameras
    # before they form; late, it only sharpens formed surfaces
    distortion_from: float = field(default=0.0, metadata={"range": "[0, 1]"})
    # weight of the tensorial encoder's total variation (0: off)
    tv: float = field(default=0.0, metadata={"range": "[0, inf)"})
    # weight of the sparse-point depth loss (0: off; "auto": from the scene's capture kind,
    # factory.nerf.space_model): rays through points triangulated from the training views should end
    # at them (factory/nerf/depth_prior.py); depth_rays of them per step
    depth: float | Literal["auto"] = field(default=0.0, metadata={"range": "[0, inf)"})
    depth_rays: int = field(default=512, metadata={"range": "[1, inf)"})
    # a per-channel gain and bias per training image while fitting (factory/nerf/exposure.py), so
    # photos' exposure differences are not painted into the field as view-dependent colour; renders
    # get the images' average exposure (False: off; "auto": from the scene's capture kind)
    exposure: bool | Literal["auto"] = False
    # coarse-to-fine (TensoRF): the tensorial grid starts `grow_from` cells across (0: at
    # encoder.resolution throughout; "auto": from the scene's capture kind, factory.nerf.space_model)
    # and grows at each fraction of the budget in `grow_at`, the sides spaced geometrically up
    # to encoder.resolution at the last one
    grow_from: int | Literal["auto"] = field(default=0, metadata={"range": "[0, inf)"})
    grow_at: list[float] = field(default_factory=list, metadata={"range": "(0, 1)"})
    # every 8th image (0, 8, 16, ...) is held out; 0: none
    heldout_every: int = field(default=8, metadata={"range": "[0, inf)"})
    # steps between held-out PSNR checks during fitting (0: only at the end)
    eval_every: int = field(default=0, metadata={"range": "[0, inf)"})
    log_every: int = field(default=25, metadata={"range": "[1, inf)"})
    seed: int = 0


@dataclass
class NerfConfig:
    preset: str = "custom"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    mlp: MlpConfig = field(default_factory=MlpConfig)
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    fit: FitConfig = field(default_factory=FitConfig)
