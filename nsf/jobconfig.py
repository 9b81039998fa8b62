"""`JobConfig`: one streaming job (configs/job-*.yaml) — scenes, buffer, workers, learner, runtime.

The NeRF, triplet and learner sections may name a preset (``preset: tiny`` loads
``configs/nerf-tiny.yaml`` / ``configs/triplets-<name>.yaml`` / ``configs/train-<name>.yaml``);
the section's other keys override it. ``--set section.key=value`` overrides are applied to the
job file first. The buffer's url defaults to ``WORKSPACE/buffers/<name>`` (``STORAGE/buffers/<name>``
with runtime.storage) and the triplet sample
size always equals the buffer's (``height`` x ``width`` pixels).

Scene entries (strings):
- ``NAME``: a scene already in ``WORKSPACE/scenes/NAME``;
- ``synth:NAME``, ``synth:NAME:LAYOUT`` or ``synth:NAME:LAYOUT:SEED``: a procedural scene, made (``synth`` section; SEED overrides its seed) on first use;
- ``PATH`` or ``NAME=PATH``: a capture (anything `nsf scene add` takes), added on first use. A
  relative PATH in the job file is read against the job file's folder, so a job runs the same
  from any folder; one a ``--set scenes=[...]`` gives is read against the current folder.
Every scene without a fitted NeRF is fitted with the ``nerf`` section before the job starts
(unless ``workers.renderer`` is ``exact``, the procedural ray caster).

``groups`` (optional) names sets of further scenes that are fitted and rendered with their own
settings, into the same buffer: each group's ``nerf`` and ``triplets`` keys go over the job's
``nerf`` and ``workers.triplets`` sections (a group's ``preset`` key starts that section from the
named preset instead), e.g. procedural scenes at a wider disparity range beside real captures.
A scene is listed once, in ``scenes`` or in one group; one ``nsf attach`` adds uses the job's own.
A field's ``range`` metadata is the interval of values the config loader accepts (nsf.config).
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from buffer.config import BufferConfig
from factory.nerf.config import NerfConfig
from factory.triplets.config import TripletConfig
from learner.config import TrainConfig
from nsf.config import ConfigError, apply_overrides, from_dict, read_yaml, resolve_preset


@dataclass
class SynthSpec:
    """How ``synth:`` scenes are made: image size in pixels, number of views, seed."""
    width: int = field(default=128, metadata={"range": "[8, inf)"})
    height: int = field(default=96, metadata={"range": "[8, inf)"})
    views: int = field(default=12, metadata={"range": "[3, inf)"})
    seed: int = 0
    supersample: int = field(default=2, metadata={"range": "[1, inf)"})


@dataclass
class WorkersConfig:
    """Scene workers. per_scene: workers per scene at start (`nsf attach --workers K` adds more).
    num_cpus / num_gpus: Ray resources per worker actor (fractions allowed); resources: custom
    Ray resources per worker (e.g. {"render_node": 1} to pin workers to nodes that have it).
    renderer: ``nerf`` (the fitted NeRF) or ``exact`` (procedural scenes only: the ray caster).
    device: torch device of the renderer; ``auto`` = cuda when the worker has a GPU.
    max_restarts: how often Ray restarts a dead worker actor (-1: always).
    write_timeout: seconds a worker waits for a lease before checking whether it should stop."""
    per_scene: int = field(default=1, metadata={"range": "[1, inf)"})
    num_cpus: float = field(default=1.0, metadata={"range": "[0, inf)"})
    num_gpus: float = field(default=0.0, metadata={"range": "[0, inf)"})
    resources: dict[str, float] = field(default_factory=dict)
    renderer: Literal["nerf", "exact"] = "nerf"
    device: str = "auto"
    seed: int = 0
    max_restarts: int = field(default=5, metadata={"range": "[-1, inf)"})
    write_timeout: float = field(default=1.0, metadata={"range": "(0, inf)"})
    triplets: TripletConfig = field(default_factory=TripletConfig)


@dataclass
class RuntimeConfig:
    """Where the job runs. mode: ``local`` (one process, no Ray) or ``ray``. address: a Ray
    cluster (``HOST:PORT``, ``ray://...``, ``auto``); None connects to $RAY_ADDRESS when set
    (inside ``ray job submit``) or starts a Ray instance here with num_cpus CPUs (None: all).
    namespace: the Ray namespace holding the job's named actors. render_per_step: local mode's
    triplets rendered per learner step. learner_num_cpus / learner_num_gpus: the learner actor's
    resources (None GPUs: 1 when the cluster has a GPU). learner_max_restarts: how often the
    driver starts a new learner actor, from the newest checkpoint, when its process dies (-1:
    always). dashboard: start Ray's dashboard with a Ray started here, bound to dashboard_host.
    max_seconds: the training budget: stop (checkpointed) after this many wall seconds of learner
    steps (waits for data included; the wait for min_fill before the first step not), summed over
    the run and the runs it resumes; the learner's one-cycle lr spans it (None: the lr spans
    learner.steps). status_every: seconds between progress lines.
    storage: an fsspec URL (``s3://bucket/nsf``) where a cluster whose nodes share no disk keeps
    what they share, opened with buffer.storage_options: the buffer (STORAGE/buffers/NAME unless
    buffer.url is given), the run folder (STORAGE/runs/NAME, mirrored by the learner's machine:
    nsf/job/run_folder.py) and each scene the workers render (STORAGE/scenes/NAME/DIGEST, stored
    once by the driver or `nsf attach`: nsf/job/shared_scenes.py); None: the workspace, a disk
    every node sees. ship_code: start the Ray actors with this checkout's packages as their
    runtime_env py_modules, so a node needs only Python, Ray and the dependencies (of the
    versions nsf/job/node_check.py compares), not our code."""
    mode: Literal["local", "ray"] = "ray"
    address: str | None = None
    namespace: str = "nsf"
    render_per_step: int = field(default=1, metadata={"range": "[0, inf)"})
    num_cpus: int | None = field(default=None, metadata={"range": "[1, inf)"})
    learner_num_cpus: float = field(default=1.0, metadata={"range": "[0, inf)"})
    learner_num_gpus: float | None = field(default=None, metadata={"range": "[0, inf)"})
    learner_max_restarts: int = field(default=3, metadata={"range": "[-1, inf)"})
    dashboard: bool = True
    dashboard_host: str = "127.0.0.1"
    max_seconds: float | None = field(default=None, metadata={"range": "(0, inf)"})
    status_every: float = field(default=10.0, metadata={"range": "(0, inf)"})
    storage: str | None = None
    ship_code: bool = False


@dataclass
class SceneGroup:
    """Scenes fitted and rendered with settings of their own (the module docstring's ``groups``).
    scenes: entries in the forms of the job's ``scenes``. nerf: the NeRF settings their fits use.
    triplets: their triplet settings; the sample size is the buffer's. The loader gives both
    whole: the job's sections with the group's keys over them."""
    scenes: list[str] = field(default_factory=list)
    nerf: NerfConfig = field(default_factory=NerfConfig)
    triplets: TripletConfig = field(default_factory=TripletConfig)


OWN_GROUP = ""
"""The key of `JobConfig.scene_groups` under which the job's own scenes and sections are."""


@dataclass
class JobConfig:
    """One streaming job; `name` names its buffer (default) and run folder (WORKSPACE/runs/NAME).
    groups: further scenes by group name, each with its own nerf and triplet settings."""
    name: str = "job"
    scenes: list[str] = field(default_factory=list)
    groups: dict[str, SceneGroup] = field(default_factory=dict)
    synth: SynthSpec = field(default_factory=SynthSpec)
    nerf: NerfConfig = field(default_factory=NerfConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    workers: WorkersConfig = field(default_factory=WorkersConfig)
    learner: TrainConfig = field(default_factory=TrainConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"name {self.name!r}: use a plain folder name")
        if not self.scene_entries():
            raise ValueError("scenes: list at least one scene (NAME, synth:NAME[:LAYOUT[:SEED]] or a capture path)")
        b = self.buffer
        for key, group in self.groups.items():
            if not key or not key.replace("-", "").replace("_", "").isalnum():
                raise ValueError(f"groups: name {key!r}: use letters, digits, - and _")
            if not group.scenes:
                raise ValueError(f"groups.{key}.scenes: list at least one scene, or remove the group")
        for key, group in self.scene_groups().items():
            t, where = group.triplets, f"groups.{key}.triplets" if key else "workers.triplets"
            if (t.height, t.width) != (b.height, b.width):
                raise ValueError(f"{where} height/width {t.height}/{t.width} differ from the buffer's "
                                 f"{b.height}/{b.width}; set only buffer.height/width")
        if self.learner.crop[0] > b.height or self.learner.crop[1] > b.width:
            raise ValueError(f"learner.crop {list(self.learner.crop)} (height, width) is larger than the "
                             f"buffer's samples (height {b.height}, width {b.width})")

    def scene_groups(self) -> dict[str, SceneGroup]:
        """Every scene entry with the settings it is fitted and rendered with: the job's own
        (``scenes``, ``nerf``, ``workers.triplets``) under OWN_GROUP, then each group's."""
        own = SceneGroup(scenes=self.scenes, nerf=self.nerf, triplets=self.workers.triplets)
        return {OWN_GROUP: own, **self.groups}

    def scene_entries(self) -> list[str]:
        """The scene entries of the job and of its groups, in that order."""
        return [entry for group in self.scene_groups().values() for entry in group.scenes]


def merge(base: dict, top: dict) -> dict:
    """`top` over `base`, recursively for nested mappings."""
    out = copy.deepcopy(base)
    for key, value in top.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _with_preset(section, kind: str, keep_key: bool, source: str, where: str) -> dict:
    """A config section with its ``preset`` (a `kind` preset file) loaded under its other keys."""
    if section is None:
        section = {}
    if not isinstance(section, dict):
        raise ConfigError(f"{source}: {where}: expected a mapping, got {section!r}")
    section = dict(section)
    name = section.get("preset") if keep_key else section.pop("preset", None)
    if name is None:
        return section
    return merge(read_yaml(resolve_preset(str(name), kind, f"{source}: {where}.preset")), section)


def _anchored(entry, folder: Path):
    """A job file's scene entry with a relative capture path (``PATH``, ``NAME=PATH``) made
    absolute against `folder`, the job file's; ``NAME``, ``synth:...``, absolute and ``~`` paths
    (and anything not a string, which the loader refuses) as they are."""
    if not isinstance(entry, str) or entry.strip().startswith("synth:"):
        return entry
    name, given, source = entry.strip().partition("=")     # the forms nsf.job.scenes.parse_entry reads
    if not given:
        name, source = "", name
        if "/" not in source and not source.startswith((".", "~")):
            return entry                                       # a workspace scene's NAME
    source = source.strip()
    if source.startswith("~") or Path(source).is_absolute():
        return entry
    path = os.path.normpath(folder / source)
    return f"{name.strip()}={path}" if given else path


def load_job(path: str | Path, workspace: str | Path, overrides: list[str] | None = None) -> JobConfig:
    """Read a job YAML (+ ``--set`` overrides) into a JobConfig for `workspace`. The file's own
    relative capture paths are read against its folder (symbolic links followed), before the
    overrides, whose paths stay relative to the current folder."""
    source = str(path)
    raw = read_yaml(path)
    folder = Path(path).resolve().parent
    groups = raw.get("groups") if isinstance(raw.get("groups"), dict) else {}
    for section in (raw, *groups.values()):            # the job's scenes, then each group's
        if isinstance(section, dict) and isinstance(section.get("scenes"), list):
            section["scenes"] = [_anchored(entry, folder) for entry in section["scenes"]]
    raw = apply_overrides(raw, overrides)
    name = raw.get("name", JobConfig.name)
    raw["nerf"] = _with_preset(raw.get("nerf"), "nerf", True, source, "nerf")
    raw["learner"] = _with_preset(raw.get("learner"), "train", False, source, "learner")
    workers = dict(raw.get("workers") or {})
    own = workers.get("triplets") if isinstance(workers.get("triplets"), dict) else {}
    triplets = _with_preset(workers.get("triplets"), "triplets", False, source, "workers.triplets")
    buffer = dict(raw.get("buffer") or {})
    runtime = raw.get("runtime") if isinstance(raw.get("runtime"), dict) else {}
    home = str(runtime["storage"]).rstrip("/") if runtime.get("storage") else str(Path(workspace))
    buffer.setdefault("url", f"{home}/buffers/{name}")
    size = {key: buffer.get(key, getattr(BufferConfig, key)) for key in ("height", "width")}
    workers["triplets"] = _sized(triplets, own, size)
    if isinstance(raw.get("groups"), dict):
        raw["groups"] = {key: _group(group, raw["nerf"], workers["triplets"], size, source, f"groups.{key}")
                         for key, group in raw["groups"].items()}
    raw["workers"], raw["buffer"] = workers, buffer
    return from_dict(JobConfig, raw, source=source, overrides=overrides)


def _group(group, nerf: dict, triplets: dict, size: dict, source: str, where: str) -> dict:
    """A group's raw section with its nerf and triplets made whole (`_over` the job's `nerf` and
    `triplets`, presets loaded); the triplet sample size the buffer's `size` unless it gives one."""
    if not isinstance(group, dict):
        raise ConfigError(f"{source}: {where}: expected a mapping (scenes, nerf, triplets), got {group!r}")
    group, given = dict(group), group.get("triplets")
    group["nerf"] = _over(group.get("nerf"), nerf, "nerf", True, source, f"{where}.nerf")
    group["triplets"] = _over(given, triplets, "triplets", False, source, f"{where}.triplets")
    if isinstance(group["triplets"], dict):
        group["triplets"] = _sized(group["triplets"], given if isinstance(given, dict) else {}, size)
    return group


def _sized(triplets: dict, given: dict, size: dict) -> dict:
    """A triplet section at the buffer's sample `size` ({height, width}), whatever a preset says,
    except for a key the section's own YAML (`given`) sets: the config check then compares it."""
    return merge(triplets, {k: v for k, v in size.items() if k not in given})


def _over(own, base: dict, kind: str, keep_key: bool, source: str, where: str):
    """A group's section: its keys over the job's `base`, or over its own ``preset`` when it
    names one; anything not a mapping as it is, for the loader to refuse by name."""
    if isinstance(own, dict) and "preset" in own:
        return _with_preset(own, kind, keep_key, source, where)
    return merge(base, own) if isinstance(own, dict) else (base if own is None else own)
