"""`nsf demo`: the whole pipeline end to end, then a report with pictures.

Every setting of scenes, NeRFs and training comes from one job file, configs/job-demo.yaml
(`demo_job`: the command line changes only what it names). Stages (each announced with a time
estimate that is rescaled by how fast the finished stages ran on this machine):
1. scenes: the job's ``synth:`` scenes (``factory.scenes.synth``) whose images are posed by SfM through
   the `nsf scene add` code path, and compared with their exact poses; or the user's captures;
2. NeRFs: one fit per scene (the job's ``nerf`` section), held-out PSNR;
3. training: the streaming job (`nsf.job.run_local` in local mode, as the file says) with the
   job's network (``tiny-quarter``) and the full NS loss (row I) for runtime.max_seconds of training;
4. evaluation: the real Middlebury Motorcycle pair (scikit-image) and, when present, the
   Middlebury 2001-2006 pairs of ../shared/data, for the trained network, the untrained one
   (same preset and seed), the shipped model (models/ns-tiny.pt, when present) and SGBM, all at ``eval_scale`` of the pair's resolution (default auto: per pair, as `nsf eval`; each
   prediction resized to the GT and scaled by gt_W / pred_W, the metrics' rule), exactly as
   the `nsf eval ... --scale` command lines the report lists for its rows;
5. report: OUT/report.md, OUT/metrics.json, OUT/model.pt, OUT/untrained.pt, OUT/demo.json,
   OUT/pictures/*.png.

Everything the pipeline makes lives in OUT/workspace (an `nsf` workspace: scenes/, buffers/,
runs/), so `nsf stats`, `nsf eval` etc. work on it afterwards.
"""
from __future__ import annotations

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
from nsf.modelref import SHIPPED, SHIPPED_LABEL, SHIPPED_MODEL, model_arg

if TYPE_CHECKING:
    from factory.scenes.scene_import import AddedScene
    from nsf.job.scenes import SceneEntry
    from nsf.jobconfig import JobConfig

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"
MIDDLEBURY = SHARED_DATA / "stereo" / "middlebury-2001-2006" / "manifest.json"
MARKER = ".nsf-demo"                  # marks a workspace the demo made (and may replace)
JOB_NAME = "demo"


@dataclass
class DemoConfig:
    """What the demo does beyond its training job (the job, scenes and NeRF settings included, is
    configs/job-demo.yaml: `demo_job`). eval_scale: fraction of the evaluation pairs' resolution
    the methods see, or "auto" (`nsf eval`'s default: chosen per pair, learner.autoscale). middlebury_limit: evaluate only the first N Middlebury pairs (None: all).
    estimates: expected wall seconds of the stages other than training (progress display only).
    smoke: a smoke-test configuration (``--fast``) whose figures mean nothing about the method."""
    eval_scale: float | str = "auto"
    middlebury_limit: int | None = None
    estimates: dict = field(default_factory=lambda: {"scenes": 150.0, "nerf": 540.0, "eval": 120.0, "report": 30.0})
    smoke: bool = False


FAST = DemoConfig(eval_scale=0.2, middlebury_limit=2, smoke=True,
                  estimates={"scenes": 40.0, "nerf": 30.0, "eval": 15.0, "report": 10.0})
FAST_OVERLAY = "demo-fast.yaml"      # in configs/: merged over the demo's job by --fast


def demo_config(fast: bool = False) -> DemoConfig:
    return FAST if fast else DemoConfig()


def demo_job(fast: bool = False, minutes: float | None = None, overrides: list[str] | None = None,
             path: str | Path | None = None) -> dict:
    """The training stage's job as plain values: the job file `path` (default configs/job-demo.yaml)
    with, and only with, what the command line changes: --fast merges configs/demo-fast.yaml
    over it, --minutes sets runtime.max_seconds, then the --set overrides."""
    from nsf.config import CONFIG_DIR, apply_overrides, read_yaml, resolve_preset
    from nsf.jobconfig import merge
    raw = read_yaml(path if path is not None else resolve_preset(JOB_NAME, "job"))
    if fast:
        raw = merge(raw, read_yaml(CONFIG_DIR / FAST_OVERLAY))
    sets = list(overrides or [])
    if minutes is not None:
        if minutes <= 0:
            raise JobError(f"--minutes {minutes}: give a positive number of minutes of training")
        sets.insert(0, f"runtime.max_seconds={float(minutes) * 60.0}")
    return apply_overrides(raw, sets)


def write_job(job: dict, out: Path, workspace: Path):
    """Write OUT/job-demo.yaml (`nsf run` reruns it) and load it as `nsf run` does -> (path, JobConfig)."""
    import yaml

    from nsf.jobconfig import load_job
    path = out / f"job-{JOB_NAME}.yaml"
    path.write_text(f"# written by nsf demo; rerun with: nsf --workspace {workspace} run {path}\n"
                    + yaml.safe_dump(job, sort_keys=False))
    return path, load_job(path, workspace)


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

def scene_add(workspace: Path, source: Path, name: str, kind: str | None = None) -> AddedScene:
    """What `nsf scene add SOURCE --name NAME --force [--kind KIND]` does in workspace (the same
    function)."""
    from factory.scenes.scene_import import ImportOptions, add_scene
    from nsf.scene_view import show_added
    added = add_scene(source, workspace / "scenes", name, ImportOptions(force=True, kind=kind))
    show_added(added, source)
    return added


def pose_error(exact_root: Path, posed_root: Path) -> dict:
    """SfM poses against the exact ones (similarity-aligned): median centre error as a fraction
    of the camera path's extent, median rotation error in degrees."""
    from factory.scenes.align import camera_extent, pose_errors
    from factory.scene import Scene
    exact, posed = Scene.load(exact_root), Scene.load(posed_root)
    by_name = {f.source_name: f.cam_from_world for f in exact.frames}
    ref = np.stack([by_name[f.source_name] for f in posed.frames])
    centre, rotation, _ = pose_errors(posed.poses, ref)
    return {"centre_error_of_extent": float(np.median(centre) / camera_extent(ref)),
            "rotation_error_deg": float(np.median(rotation))}


def synth_entries(job: JobConfig) -> list[SceneEntry]:
    """The job's scene entries, each a ``synth:`` one (the demo poses those by SfM), or JobError."""
    from nsf.job.scenes import parse_entry
    entries = [parse_entry(e) for e in job.scenes]
    other = [e.name for e in entries if e.kind != "synth"]
    if other:
        raise JobError(f"the demo's job lists scenes {other} that are not synth:NAME[:LAYOUT] entries; "
                       f"give captures with --scenes, or train on them with `nsf run`")
    return entries


def procedural_scenes(job: JobConfig, workspace: Path) -> list[dict]:
    """Make each synth: scene of the job (its ``synth`` section) in workspace/exact/, pose its
    images by SfM into scenes/ (the `nsf scene add` path)."""
    from factory.scenes.synth import make_scene
    s = job.synth
    out = []
    for entry in synth_entries(job):
        exact = workspace / "exact" / entry.name
        start = time.perf_counter()
        make_scene(exact, entry.name, layout=entry.layout, n_views=s.views, width=s.width, height=s.height,
                   seed=entry.synth_seed(job), supersample=s.supersample, force=True, progress=True)
        made = time.perf_counter() - start
        added = scene_add(workspace, exact / "images", entry.name, kind="procedural")   # a closed room
        root, sfm = added.root, added.scene.sfm or {}
        out.append({"name": entry.name, "kind": f"procedural ({entry.layout})", "root": str(root), "images": s.views,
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

def fit_nerfs(job: JobConfig, scenes: list[dict]) -> None:
    """Fit every scene's NeRF with the job's nerf section (its space model from each scene's
    capture kind, as `nsf scene fit` does), each the scene's finished model (forced: the demo
    reports the NeRFs it fitted); adds psnr/seconds. Ctrl-C keeps the steps done as the
    candidate and ends the demo with a line saying so (KeyboardInterrupt, exit 130)."""
    from common.device import resolve_device
    from factory.nerf import fit_scene
    from factory.nerf.lifecycle import model_paths
    from nsf.job.stopping import stop_on_signals
    for s in scenes:
        with stop_on_signals() as stop:
            report = fit_scene(s["root"], job.nerf, progress=True, device=resolve_device("auto"), stop=stop, force=True)
        if report is None or report.status == "interrupted":
            kept = ("nothing written" if report is None else f"kept its {report.steps} of {report.target_steps} "
                    f"steps in {model_paths(s['root'], 'candidate')[0]}")
            raise KeyboardInterrupt(f"demo interrupted while fitting scene {s['name']!r}: {kept} "
                                    f"(`nsf scene fit {s['name']} --resume --workspace {Path(s['root']).parent.parent}` "
                                    f"continues it)")
        s.update(nerf_preset=job.nerf.preset, nerf_steps=report.steps, nerf_seconds=report.seconds,
                 space=report.space,
                 heldout_psnr=report.heldout_psnr, heldout_views=len(report.heldout_views))
        print(f"nsf demo: {s['name']}: NeRF {report.steps} steps in {report.seconds:.0f} s, "
              f"held-out PSNR {report.heldout_psnr} dB", flush=True)


# -- stage 3: the streaming job ----------------------------------------------------------------------

def train(job: JobConfig, job_file: Path, workspace: Path) -> dict:
    """The streaming job (runtime.mode: local in one process, ray on Ray) -> its summary."""
    start = time.perf_counter()
    if job.runtime.mode == "local":
        from nsf.job.local import run_local
        summary = run_local(job, workspace)
    else:
        from nsf.job.cluster.runtime import run_ray
        summary = run_ray(job, workspace)
    summary["seconds"] = time.perf_counter() - start
    summary["job_file"] = str(job_file)
    return summary


def export_model(checkpoint: str, path: Path, summary: dict) -> Path:
    """The trained weights alone (no optimizer state) as a checkpoint `nsf eval --model` reads."""
    from learner.models import weights_only
    return weights_only(checkpoint, path, {"made_by": "nsf demo", "train_seconds": round(summary["seconds"], 1)})


# -- stage 4: evaluation -----------------------------------------------------------------------------

def untrained_checkpoint(seed: int, model_path: Path, path: Path) -> Path:
    """The untrained network (the trained one's preset, built after seeding torch as the Learner
    does) as a checkpoint, so `nsf eval --model` reproduces its rows of the report too."""
    from learner.models import load_checkpoint, save_untrained
    trained, _ = load_checkpoint(model_path)
    return save_untrained(path, trained.config_name or "tiny", seed, {"made_by": "nsf demo"})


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
    from learner.autoscale import AUTO, auto_scale_for
    from learner.evaluate import at_scale, evaluate, make_predictor
    from learner.models import checkpoint_info
    predictors = {label: make_predictor(model_path=path)[0] for label, path in checkpoints.items()}
    predictors["sgbm"] = make_predictor(method="sgbm")[0]
    method_args = {label: ["--model", model_arg(path)] for label, path in checkpoints.items()} | {"sgbm": ["--method", "sgbm"]}
    scales = {label: auto_scale_for(None, checkpoint_info(path)) if config.eval_scale == AUTO else config.eval_scale
              for label, path in checkpoints.items()}
    scales["sgbm"] = auto_scale_for("sgbm") if config.eval_scale == AUTO else config.eval_scale
    datasets, specs = eval_datasets(config), eval_specs()
    metrics, commands = {}, {}
    for dname, samples in datasets.items():
        cut = config.middlebury_limit is not None and len(samples) == config.middlebury_limit
        limit = ["--limit", str(len(samples))] if cut else []
        metrics[dname], commands[dname] = {}, {}
        for label, predict in predictors.items():
            result = metrics[dname][label] = evaluate(predict, samples, name=dname, method=label, progress=True,
                                                      scale=scales[label])
            commands[dname][label] = shlex.join(["nsf", "eval", *method_args[label], "--dataset", specs[dname],
                                                 "--scale", str(config.eval_scale), *limit])
            seen = sorted({row["scale"] for row in result["per_image"]})
            print(f"nsf demo: {label} on {dname} (inputs at {'/'.join(f'{f:g}' for f in seen)}x): bad-2 "
                  f"{result['all']['bad2']:.1f} %, EPE {result['all']['epe']:.2f} px", flush=True)
    return metrics, {label: at_scale(p, scales[label]) for label, p in predictors.items()}, datasets, commands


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


def run_demo(config: DemoConfig, job: dict, out: Path, captures: list[Path] | None = None) -> dict:
    """Run every stage into `out`, training the job `job` (plain values, `demo_job`; with
    captures, on them instead of its scenes) -> the demo summary (also OUT/demo.json)."""
    from nsf.config import to_dict
    from nsf.report import demo_markdown, demo_pictures
    out = Path(out).resolve()
    workspace = out / "workspace"
    if workspace.exists() and not (workspace / MARKER).exists():
        raise JobError(f"{workspace}: exists and was not made by nsf demo; choose another --out")
    (out / "pictures").mkdir(parents=True, exist_ok=True)
    job_file, job_config = write_job(job, out, workspace)      # a bad job fails before any work
    if not captures:
        synth_entries(job_config)
    if workspace.exists():
        shutil.rmtree(workspace)
    workspace.mkdir(parents=True)
    (workspace / MARKER).write_text("made by nsf demo; replaced by the next run with the same --out\n")
    minutes = (job_config.runtime.max_seconds or 0.0) / 60.0
    stages = Stages({"scenes": config.estimates["scenes"], "nerf": config.estimates["nerf"],
                     "train": minutes * 60.0, "eval": config.estimates["eval"],
                     "report": config.estimates["report"]}, adapt=not captures)
    summary = {"config": to_dict(config), "machine": machine(), "captures": [str(p) for p in captures or []]}
    started = time.perf_counter()

    stages.begin("scenes", "your captures, posed like `nsf scene add`" if captures
                 else f"{len(job_config.scenes)} procedural scenes, posed by SfM from their images")
    scenes = capture_scenes(captures, workspace) if captures else procedural_scenes(job_config, workspace)
    stages.end()
    if captures:
        job_file, job_config = write_job(dict(job, scenes=[s["name"] for s in scenes]), out, workspace)
    summary["job"] = to_dict(job_config)
    per_scene = config.estimates["nerf"] / max(1, len(job.get("scenes") or []))
    stages.estimates["nerf"] = per_scene * len(scenes)
    stages.begin("nerf", f"fit {len(scenes)} NeRF{'s' if len(scenes) > 1 else ''} ({job_config.nerf.preset} preset)")
    fit_nerfs(job_config, scenes)
    stages.end()
    stages.begin("train", f"streaming job, {job_config.runtime.mode} mode, {job_config.learner.model} RAFT-Stereo, "
                          f"loss row {job_config.learner.loss_row}, {minutes:g} min")
    training = train(job_config, job_file, workspace)
    model_path = export_model(training["checkpoint"], out / "model.pt", training)
    stages.end()
    stages.begin("eval", "trained vs untrained vs SGBM on real stereo pairs")
    checkpoints = {"trained": model_path,
                   "untrained": untrained_checkpoint(job_config.learner.seed, model_path, out / "untrained.pt")}
    shipped = SHIPPED / f"{SHIPPED_MODEL}.pt"
    if shipped.is_file():
        checkpoints[SHIPPED_LABEL] = shipped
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
