"""`nsf demo`: the whole pipeline end to end, then a report with pictures.

Stages (each announced with a time estimate that is rescaled by how fast the finished stages
ran on this machine):
1. scenes: procedural scenes (``factory.synth``) whose images are posed by SfM through the
   `nsf scene add` code path, and compared with their exact poses; or the user's captures;
2. NeRFs: one fit per scene (``cpu`` preset), held-out PSNR;
3. training: the streaming job in local mode (`nsf.job.run_local`) with the ``tiny`` stereo
   preset and the full NS loss (row I) for a bounded wall time;
4. evaluation: the real Middlebury Motorcycle pair (scikit-image) and, when present, the
   Middlebury 2001-2006 pairs of ../shared/data, for the trained network, the untrained one
   (same preset and seed) and SGBM, all at ``eval_scale`` of the pair's resolution (each
   prediction resized to the GT and scaled by gt_W / pred_W, the metrics' rule), exactly as
   the `nsf eval ... --scale` command lines the report lists for its rows;
5. report: OUT/report.md, OUT/metrics.json, OUT/model.pt, OUT/untrained.pt, OUT/demo.json,
   OUT/pictures/*.png.

Everything the pipeline makes lives in OUT/workspace (an `nsf` workspace: scenes/, buffers/,
runs/), so `nsf stats`, `nsf eval` etc. work on it afterwards.
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nsf.errors import JobError

if TYPE_CHECKING:
    from factory.scene_import import AddedScene

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"
MIDDLEBURY = SHARED_DATA / "stereo" / "middlebury-2001-2006" / "manifest.json"
MARKER = ".nsf-demo"                  # marks a workspace the demo made (and may replace)
JOB_NAME = "demo"


@dataclass
class DemoConfig:
    """Sizes and budgets of one demo run (pixels, seconds, counts).

    views: images per procedural layout; scene_hw: their (height, width). nerf_steps,
    nerf_seconds (per scene: whichever runs out first ends its fit) and nerf_overrides
    (``section.key=value``) adjust the NeRF preset (fewer samples per ray render triplets faster
    on CPU). buffer_hw: (height, width) of the triplets; crop_hw: the learner's (height, width)
    crop; disparity_range: median disparity per triplet (pixels at buffer_hw). smoke: a
    smoke-test configuration (``--fast``) whose figures mean nothing about the method.
    lr: the learner's peak learning rate (one-cycle schedule) for runs of at least lr_steps
    steps, short_lr below: over ~500+ steps 2e-3 trains much further than the tiny preset's
    4e-4, over 150 steps it overshoots (benchmarks/README.md, "Figures behind the code").
    seconds_per_step: expected wall time per learner step including its share of rendering,
    used to set the learner's steps (so its lr schedule ends with the budget); the budget
    itself is a hard stop. eval_scale: fraction of the evaluation pairs' resolution
    the methods see. middlebury_limit: evaluate only the first N Middlebury pairs (None: all).
    estimates: expected wall seconds of the stages other than training (progress display only).
    """
    minutes: float = 12.0
    layouts: tuple[str, ...] = ("room", "objects", "forward")
    views: tuple[int, ...] = (24, 24, 16)
    scene_hw: tuple[int, int] = (240, 320)
    supersample: int = 2
    nerf_preset: str = "cpu"
    nerf_steps: int | None = 3000
    nerf_seconds: float | None = 150.0
    nerf_overrides: tuple[str, ...] = ("render.samples=64", "render.render_samples=128", "fit.samples_per_batch=32768")
    buffer_hw: tuple[int, int] = (112, 224)
    capacity: int = 160
    min_fill: int = 6
    samples_per_insert: float = 16.0
    disparity_range: tuple[float, float] = (3.0, 28.0)
    min_ao_fraction: float = 0.3
    crop_hw: tuple[int, int] = (96, 192)
    lr: float = 2e-3
    short_lr: float = 4e-4
    lr_steps: int = 500
    seconds_per_step: float = 1.0
    eval_scale: float = 0.5
    middlebury_limit: int | None = None
    seed: int = 0
    estimates: dict = field(default_factory=lambda: {"scenes": 150.0, "nerf": 540.0, "eval": 120.0, "report": 30.0})
    smoke: bool = False


FAST = DemoConfig(minutes=0.4, layouts=("room", "forward"), views=(8, 8), scene_hw=(120, 160), supersample=1,
                  nerf_preset="tiny", nerf_steps=60, nerf_seconds=None, nerf_overrides=(), buffer_hw=(64, 128), capacity=32,
                  min_fill=4, samples_per_insert=4.0, disparity_range=(2.0, 12.0), min_ao_fraction=0.0,
                  crop_hw=(64, 128), seconds_per_step=0.5, eval_scale=0.2, middlebury_limit=2,
                  estimates={"scenes": 40.0, "nerf": 30.0, "eval": 15.0, "report": 10.0}, smoke=True)


def demo_config(fast: bool = False, minutes: float | None = None) -> DemoConfig:
    base = FAST if fast else DemoConfig()
    if minutes is not None:
        if minutes <= 0:
            raise JobError(f"--minutes {minutes}: give a positive number of minutes of training")
        base = dataclasses.replace(base, minutes=float(minutes))
    return base


# -- progress --------------------------------------------------------------------------------------

class Stages:
    """Announces each stage with its estimated duration and the estimated time left in all;
    estimates of later stages are scaled by (actual / estimated) of the stages done so far
    (adapt=False: not scaled, for work unlike the estimates' own, e.g. a user's capture).
    Records each stage's wall seconds and this process's CPU seconds (all its threads): on a
    shared machine the CPU time is the figure other processes' load does not move."""

    def __init__(self, estimates: dict[str, float], adapt: bool = True) -> None:
        self.estimates = dict(estimates)
        self.adapt = adapt
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}
        self.current: tuple[str, float, float] | None = None

    def _speed(self) -> float:
        done = [k for k in self.seconds if k in self.estimates and self.estimates[k] > 0]
        if not done or not self.adapt:
            return 1.0
        return sum(self.seconds[k] for k in done) / sum(self.estimates[k] for k in done)

    def begin(self, name: str, title: str) -> None:
        speed = self._speed() if name != "train" else 1.0
        this = self.estimates.get(name, 0.0) * speed
        left = sum(v * (1.0 if k == "train" else self._speed()) for k, v in self.estimates.items()
                   if k not in self.seconds)
        index = list(self.estimates).index(name) + 1
        print(f"\n== nsf demo: stage {index}/{len(self.estimates)}: {title} "
              f"(about {_minutes(this)}; about {_minutes(left)} left in all) ==", flush=True)
        self.current = (name, time.perf_counter(), time.process_time())

    def end(self) -> float:
        name, start, cpu_start = self.current
        self.seconds[name] = time.perf_counter() - start
        self.cpu_seconds[name] = time.process_time() - cpu_start
        print(f"== {name} done in {_minutes(self.seconds[name])} "
              f"({_minutes(self.cpu_seconds[name])} of CPU time in this process) ==", flush=True)
        return self.seconds[name]


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


# -- stage 1: scenes ---------------------------------------------------------------------------------

def scene_add(workspace: Path, source: Path, name: str) -> AddedScene:
    """What `nsf scene add SOURCE --name NAME --force` does in workspace (the same function)."""
    from factory.scene_import import ImportOptions, add_scene
    from nsf.scene_view import show_added
    added = add_scene(source, workspace / "scenes", name, ImportOptions(force=True))
    show_added(added, source)
    return added


def pose_error(exact_root: Path, posed_root: Path) -> dict:
    """SfM poses against the exact ones (similarity-aligned): median centre error as a fraction
    of the camera path's extent, median rotation error in degrees."""
    from factory.align import camera_extent, pose_errors
    from factory.scene import Scene
    exact, posed = Scene.load(exact_root), Scene.load(posed_root)
    by_name = {f.source_name: f.cam_from_world for f in exact.frames}
    ref = np.stack([by_name[f.source_name] for f in posed.frames])
    centre, rotation, _ = pose_errors(posed.poses, ref)
    return {"centre_error_of_extent": float(np.median(centre) / camera_extent(ref)),
            "rotation_error_deg": float(np.median(rotation))}


def procedural_scenes(config: DemoConfig, workspace: Path) -> list[dict]:
    """Make each layout's scene in workspace/exact/, pose its images by SfM into scenes/."""
    from factory.synth import make_scene
    height, width = config.scene_hw
    out = []
    for k, (layout, views) in enumerate(zip(config.layouts, config.views)):
        name = f"demo-{layout}"
        exact = workspace / "exact" / name
        start = time.perf_counter()
        make_scene(exact, name, layout=layout, n_views=views, width=width, height=height,
                   seed=config.seed + k, supersample=config.supersample, force=True, progress=True)
        made = time.perf_counter() - start
        added = scene_add(workspace, exact / "images", name)
        root, sfm = added.root, added.scene.sfm or {}
        out.append({"name": name, "kind": f"procedural ({layout})", "root": str(root), "images": views,
                    "registered": sfm.get("registered"), "total": sfm.get("total"),
                    "reprojection_error_px": sfm.get("reprojection_error_px"),
                    "synth_seconds": made, "sfm_seconds": time.perf_counter() - start - made,
                    **pose_error(exact, root)})
    return out


def capture_name(path: Path, taken: set[str]) -> str:
    base = "".join(c if c.isalnum() or c in "-_" else "-" for c in (path.stem if path.is_file() else path.name))
    name, k = base or "capture", 2
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    return name


def capture_scenes(paths: list[Path], workspace: Path) -> list[dict]:
    """Each capture added as `nsf scene add` would (SfM for images and videos)."""
    out, taken = [], set()
    for path in paths:
        path = path.expanduser().resolve()
        name = capture_name(path, taken)
        taken.add(name)
        start = time.perf_counter()
        added = scene_add(workspace, path, name)
        scene, root = added.scene, added.root
        sfm = scene.sfm or {}
        out.append({"name": name, "kind": f"capture ({added.kind}) {path}", "root": str(root),
                    "images": sfm.get("total", len(scene.frames)), "registered": sfm.get("registered", len(scene.frames)),
                    "total": sfm.get("total", len(scene.frames)),
                    "reprojection_error_px": sfm.get("reprojection_error_px"),
                    "sfm_seconds": time.perf_counter() - start})
    return out


# -- stage 2: NeRFs --------------------------------------------------------------------------------------

def fit_nerfs(config: DemoConfig, scenes: list[dict]) -> None:
    """Fit every scene's NeRF (cpu preset; contracted space for real captures); adds psnr/seconds."""
    from factory.nerf import NerfConfig, fit_scene
    from factory.nerf.config import CAPTURE_OVERRIDES
    from common.device import resolve_device
    from nsf.config import load, resolve_preset
    for s in scenes:
        overrides = list(config.nerf_overrides) + ([] if s["kind"].startswith("procedural") else list(CAPTURE_OVERRIDES))
        if config.nerf_steps is not None:
            overrides.append(f"fit.steps={config.nerf_steps}")
        if config.nerf_seconds is not None:
            overrides.append(f"fit.max_seconds={config.nerf_seconds}")
        nerf = load(NerfConfig, resolve_preset(config.nerf_preset, "nerf"), overrides)
        report = fit_scene(s["root"], nerf, progress=True, device=resolve_device("auto"))
        s.update(nerf_preset=nerf.preset, nerf_steps=report["steps"], nerf_seconds=report["seconds"],
                 heldout_psnr=report["heldout_psnr"], heldout_views=len(report["heldout_views"]))
        print(f"nsf demo: {s['name']}: NeRF {report['steps']} steps in {report['seconds']:.0f} s, "
              f"held-out PSNR {report['heldout_psnr']} dB", flush=True)


# -- stage 3: the streaming job ----------------------------------------------------------------------

def job_dict(config: DemoConfig, scene_names: list[str]) -> dict:
    """The job file of the training stage (written to OUT/job-demo.yaml; `nsf run` can rerun it)."""
    height, width = config.buffer_hw
    budget = config.minutes * 60.0
    steps = max(10, int(budget / config.seconds_per_step))
    return {
        "name": JOB_NAME,
        "scenes": list(scene_names),
        "nerf": {"preset": config.nerf_preset},
        "buffer": {"capacity": config.capacity, "height": height, "width": width, "min_fill": config.min_fill,
                   "sampler": "scene_balanced", "samples_per_insert": config.samples_per_insert,
                   "spi_error_margin": 4.0 * config.samples_per_insert, "lease_seconds": 120.0,
                   "snapshot_seconds": 10.0},
        "workers": {"per_scene": 1, "renderer": "nerf", "seed": config.seed,
                    "triplets": {"preset": "default", "disparity_range": list(config.disparity_range),
                                 "min_ao_fraction": config.min_ao_fraction}},
        "learner": {"preset": "tiny", "crop": list(config.crop_hw), "steps": steps,
                    "lr": config.lr if steps >= config.lr_steps else config.short_lr,
                    "seed": config.seed, "checkpoint_every": max(10, steps // 4), "log_every": max(1, steps // 200),
                    "image_every": max(10, steps // 10), "loss_row": "I",
                    "augment": {"eraser_size": [max(1, config.crop_hw[0] // 8), max(2, config.crop_hw[0] // 4)]}},
        # render_per_step 0: render only when the rate limiter has no sample to give (a CPU
        # NeRF triplet costs seconds, a tiny learner step a fraction of one), so the learner
        # trains at samples_per_insert uses per triplet instead of waiting on every render.
        "runtime": {"mode": "local", "render_per_step": 0, "max_seconds": budget,
                    "status_every": 30.0},
    }


def train(config: DemoConfig, scenes: list[dict], workspace: Path, out: Path) -> dict:
    import yaml

    from nsf.job.local import run_local
    from nsf.jobconfig import load_job
    job_file = out / "job-demo.yaml"
    job_file.write_text("# written by nsf demo; rerun with: nsf --workspace "
                        f"{workspace} run {job_file} --local\n"
                        + yaml.safe_dump(job_dict(config, [s["name"] for s in scenes]), sort_keys=False))
    job = load_job(job_file, workspace)
    start = time.perf_counter()
    summary = run_local(job, workspace)
    summary["seconds"] = time.perf_counter() - start
    summary["job_file"] = str(job_file)
    return summary


def export_model(checkpoint: str, path: Path, summary: dict) -> Path:
    """The trained weights alone (no optimizer state) as a checkpoint `nsf eval --model` reads."""
    from learner.models import load_checkpoint, save_checkpoint
    model, info = load_checkpoint(checkpoint)
    return save_checkpoint(path, model, {"step": info.get("step"), "source": str(checkpoint),
                                          "loss_row": "I", "made_by": "nsf demo",
                                          "train_seconds": round(summary["seconds"], 1)})


# -- stage 4: evaluation -----------------------------------------------------------------------------

def untrained_checkpoint(config: DemoConfig, model_path: Path, path: Path) -> Path:
    """The untrained network (the trained one's preset, built after seeding torch as the Learner
    does) as a checkpoint, so `nsf eval --model` reproduces its rows of the report too."""
    import torch

    from learner.models import build_model, load_checkpoint, save_checkpoint
    trained, _ = load_checkpoint(model_path)
    torch.manual_seed(config.seed)
    return save_checkpoint(path, build_model(trained.preset or "tiny"), {"step": 0, "made_by": "nsf demo"})


def eval_specs() -> dict[str, str]:
    """report name -> `nsf eval --dataset` spec: the Motorcycle pair, Middlebury 2001-2006 when present."""
    specs = {"motorcycle": "motorcycle"}
    if MIDDLEBURY.is_file():
        specs["middlebury-2001-2006"] = f"middlebury-legacy:{MIDDLEBURY}"
    return specs


def eval_datasets(config: DemoConfig) -> dict:
    """report name -> list of StereoSample: the first middlebury_limit pairs (None: all) of each set."""
    from learner.datasets import open_dataset
    return {name: open_dataset(spec)[:config.middlebury_limit] for name, spec in eval_specs().items()}


def evaluate_all(config: DemoConfig, checkpoints: dict[str, Path]) -> tuple[dict, dict, dict, dict]:
    """Each checkpoint's network and SGBM, made and scored as `nsf eval` does, at eval_scale.

    -> (metrics {dataset: {method: result}}, predictors at eval_scale (for the pictures),
    datasets {dataset: samples}, commands {dataset: {method: the `nsf eval` command line that
    reproduces the row, run in the folder of the checkpoints}}).
    """
    from learner.evaluate import at_scale, evaluate, make_predictor
    predictors = {label: make_predictor(model_path=path)[0] for label, path in checkpoints.items()}
    predictors["sgbm"] = make_predictor(method="sgbm")[0]
    method_args = {label: ["--model", path.name] for label, path in checkpoints.items()} | {"sgbm": ["--method", "sgbm"]}
    datasets, specs = eval_datasets(config), eval_specs()
    metrics, commands = {}, {}
    for dname, samples in datasets.items():
        cut = config.middlebury_limit is not None and len(samples) == config.middlebury_limit
        limit = ["--limit", str(len(samples))] if cut else []
        metrics[dname], commands[dname] = {}, {}
        for label, predict in predictors.items():
            result = metrics[dname][label] = evaluate(predict, samples, name=dname, method=label, progress=True,
                                                      scale=config.eval_scale)
            commands[dname][label] = shlex.join(["nsf", "eval", *method_args[label], "--dataset", specs[dname],
                                                 "--scale", str(config.eval_scale), *limit])
            print(f"nsf demo: {label} on {dname} (inputs at {config.eval_scale:g}x): bad-2 "
                  f"{result['all']['bad2']:.1f} %, EPE {result['all']['epe']:.2f} px", flush=True)
    return metrics, {label: at_scale(p, config.eval_scale) for label, p in predictors.items()}, datasets, commands


# -- stage 5: report -----------------------------------------------------------------------------------

def machine() -> dict:
    import torch
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
            "python": platform.python_version(), "torch": torch.__version__, "os": platform.platform(),
            "load_average_1_5_15": [round(x, 2) for x in load]}


def run_demo(config: DemoConfig, out: Path, captures: list[Path] | None = None) -> dict:
    """Run every stage into `out` -> the demo summary (also OUT/demo.json)."""
    from nsf.report import demo_markdown, demo_pictures
    out = Path(out).resolve()
    workspace = out / "workspace"
    if workspace.exists():
        if not (workspace / MARKER).exists():
            raise JobError(f"{workspace}: exists and was not made by nsf demo; choose another --out")
        shutil.rmtree(workspace)
    (out / "pictures").mkdir(parents=True, exist_ok=True)
    workspace.mkdir(parents=True)
    (workspace / MARKER).write_text("made by nsf demo; replaced by the next run with the same --out\n")
    per_scene = config.estimates["nerf"] / len(config.layouts)
    stages = Stages({"scenes": config.estimates["scenes"], "nerf": config.estimates["nerf"],
                     "train": config.minutes * 60.0, "eval": config.estimates["eval"],
                     "report": config.estimates["report"]}, adapt=not captures)
    summary = {"config": dataclasses.asdict(config), "machine": machine(), "captures": [str(p) for p in captures or []]}
    started = time.perf_counter()

    stages.begin("scenes", "your captures, posed like `nsf scene add`" if captures
                 else f"{len(config.layouts)} procedural scenes, posed by SfM from their images")
    scenes = capture_scenes(captures, workspace) if captures else procedural_scenes(config, workspace)
    stages.end()
    stages.estimates["nerf"] = per_scene * len(scenes)
    stages.begin("nerf", f"fit {len(scenes)} NeRF{'s' if len(scenes) > 1 else ''} ({config.nerf_preset} preset)")
    fit_nerfs(config, scenes)
    stages.end()
    stages.begin("train", f"streaming job, local mode, tiny RAFT-Stereo, full NS loss, {config.minutes:g} min")
    training = train(config, scenes, workspace, out)
    model_path = export_model(training["checkpoint"], out / "model.pt", training)
    stages.end()
    stages.begin("eval", "trained vs untrained vs SGBM on real stereo pairs")
    checkpoints = {"trained": model_path, "untrained": untrained_checkpoint(config, model_path, out / "untrained.pt")}
    metrics, predictors, datasets, commands = evaluate_all(config, checkpoints)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    stages.end()
    stages.begin("report", "pictures and report.md")
    summary.update(scenes=scenes, training=training, model=str(model_path), eval_commands=commands)
    pictures = demo_pictures(out, summary, metrics, predictors, datasets)
    stages.end()
    summary["stage_seconds"] = stages.seconds
    summary["stage_cpu_seconds"] = stages.cpu_seconds
    summary["total_seconds"] = time.perf_counter() - started
    (out / "report.md").write_text(demo_markdown(out, summary, metrics, pictures))
    (out / "demo.json").write_text(json.dumps(summary, indent=1, default=str))
    print(f"\nnsf demo: done in {_minutes(summary['total_seconds'])}: {out / 'report.md'}"
          + (" (a smoke run: its numbers say nothing about the method)" if config.smoke else ""), file=sys.stderr)
    return summary
