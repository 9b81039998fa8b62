"""NeRF benchmark: prints one JSON line of figures.

- synth: seconds of fitting until the held-out PSNR first reaches 25 dB on a procedural room
  (tiny preset, held-out PSNR checked every `--eval-every` steps; fitting time only);
- fern (LLFF) and fox (transforms.json): held-out PSNR after a fixed step budget (cpu preset,
  contracted space);
- rays/s of the same fitted model rendered with the occupancy grid and densely (the ratio is
  the figure), in the same run;
- triplets/s at 512x256 and 768x384 through factory.triplets.sampling;
- peak memory (process RSS; CUDA allocator peak when on a GPU).

--real instead fits each of the ten real captures of ../shared/data/scenes (or --scenes) for a
wall budget: the capture added as `nsf scene add` adds it (factory.scenes.scene_import; the Strecha
scenes from their ground-truth cameras.json), the cpu preset with fit.max_seconds = --budget, then
per scene the capture kind and space, fit seconds and steps, the PSNR of the last logged training
batch, the held-out PSNR (every 8th view),
triplets/s at 256x512 from ONE gated triplet (configs/job-real.yaml's triplet settings with
the disparity range scaled to the width and the photometric check off, so that its warp ratio
is measured, not filtered; rejected renders included: a rough figure) and the warp
ratio (factory.triplets.gates.warp_ratio) of every triplet rendered; with
--sheets DIR also 4 triplets at 192x96 (the same settings) drawn as one contact sheet per scene (DIR/SCENE.png);
--labels N also N triplets rendered at configs/job-real.yaml's triplet settings (its quality
gate, photometric check included), counted as kept or rejected by reason: the share of a real
job's renders that become labels;
--set KEY=VALUE (repeatable) changes the cpu preset for every scene and is recorded;
--workspace DIR keeps the added and fitted scenes in DIR/scenes (else a temporary folder), where
`nsf run configs/job-real.yaml --workspace DIR` finds them fitted;
--jobs N fits N scenes at a time, each in a child process, and still prints one JSON line (the
six captures at 20 minutes take an hour with --jobs 2 on 2 cores instead of two);
--views N fits each capture on N of its training views only (evenly spaced among those the whole
capture trains on), held out against the views the whole capture holds out (as many of them as
the smaller scene's every-8th split holds out): a few-view capture with the same held-out photos.

Usage: python benchmarks/nerf.py [--device cpu|cuda] [--steps N] [--quick]
       python benchmarks/nerf.py --real [--budget SECONDS] [--scenes a,b] [--sheets DIR] [--set KEY=VALUE]
                                    [--labels N] [--workspace DIR] [--jobs N] [--views N]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"
JOB_REAL = ROOT / "configs" / "job-real.yaml"

from common.device import resolve_device  # noqa: E402
from factory.nerf import NerfConfig, fit_scene, load_nerf  # noqa: E402
from factory.triplets.gates import warp_ratio  # noqa: E402
from factory.errors import FactoryError  # noqa: E402
from factory.nerf.views import split_views  # noqa: E402
from factory.nerf.volume_render import image_rays, march_rays, render_rays  # noqa: E402
from factory.scene import Scene  # noqa: E402
from factory.scenes.scene_import import add_scene  # noqa: E402
from factory.nerf.space_model import SECTION  # noqa: E402
from factory.scenes.synth import make_scene  # noqa: E402
from factory.triplets.config import TripletConfig  # noqa: E402
from factory.triplets.sampling import sample_triplet, warp_ratio_check  # noqa: E402
from factory.triplets.worker import SceneWorker  # noqa: E402
from nsf.config import ConfigError, load, resolve_preset  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402
from nsf.sizes import format_size  # noqa: E402


def preset(name: str, overrides: list[str]) -> NerfConfig:
    return load(NerfConfig, resolve_preset(name, "nerf"), overrides)


def seconds_to(report, target: float) -> float | None:
    """Fitting seconds until the held-out PSNR of a FitReport's curve first reached target dB."""
    for row in report.psnr_curve:
        if row["heldout_psnr"] is not None and row["heldout_psnr"] >= target:
            return row["seconds"]
    return None


def rays_per_second(renderer, scene: Scene, device: str) -> dict:
    """Render one held-out view with and without the occupancy grid (same model, same run,
    both with early ray termination, as images are rendered), and with the grid but without
    early termination (render_rays, the fitting path) for reference; one warm-up round, then
    three rounds alternating the three ways, median seconds of each."""
    f = scene.frames[0]
    K = torch.tensor(f.K, dtype=torch.float32, device=device)
    P = torch.tensor(f.cam_from_world, dtype=torch.float32, device=device)
    o, d = image_rays(K, P, f.height, f.width)
    model, chunk = renderer.model, renderer.model.config.render.chunk
    ways = {"grid": lambda a, b: march_rays(model, a, b, scene.near, scene.far, use_grid=True),
            "dense": lambda a, b: march_rays(model, a, b, scene.near, scene.far, use_grid=False),
            "grid_no_early_termination": lambda a, b: render_rays(model, a, b, scene.near, scene.far, use_grid=True)}
    seconds = {name: [] for name in ways}
    evaluated = {}
    for round_ in range(4):                                           # round 0 warms up; then alternate
        for name, fn in ways.items():
            start, count = time.perf_counter(), 0
            with torch.no_grad():
                for i in range(0, len(o), chunk):
                    count += fn(o[i:i + chunk], d[i:i + chunk])["evaluated"]
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if round_:
                seconds[name].append(time.perf_counter() - start)
            evaluated[name] = count
    out = {name: {"rays_per_s": round(len(o) / float(np.median(seconds[name])), 1),
                  "samples_per_ray": round(evaluated[name] / len(o), 2)} for name in ways}
    out["ratio"] = round(out["grid"]["rays_per_s"] / out["dense"]["rays_per_s"], 3)
    out["early_termination_ratio"] = round(out["grid"]["rays_per_s"] / out["grid_no_early_termination"]["rays_per_s"], 3)
    return out


REAL_SCENES = ("fern", "fox", "fountain-P11", "entry-P10", "castle-P19", "castle-P30",
               "gold-cape", "ultraman", "stitch", "snow-miku")
SHEET_TRIPLETS, SHEET_HW = 4, (96, 192)      # (height, width): 4 small triplets a sheet
SHEET_MAX_BYTES = 300_000       # a contact sheet above this is re-encoded with a 256-colour palette, dithered


def add_real(name: str, work: Path) -> tuple[Path | None, dict]:
    """Add the capture ../shared/data/scenes/NAME into work/scenes as `nsf scene add` does ->
    (scene root, {"source": llff | transforms | cameras | images, "add_seconds"}), or (None, {"skipped"})."""
    src = DATA / "scenes" / name
    if not src.exists():
        return None, {"skipped": f"{src} missing"}
    start = time.perf_counter()
    added = add_scene(src, work / "scenes", name)
    return added.root, {"source": added.kind, "add_seconds": round(time.perf_counter() - start, 2)}


def subsample_views(root: Path, views: int, heldout_every: int) -> dict:
    """Keep `views` of the scene's training views (evenly spaced among split_views' training
    views) and its held-out views, reordered so that split_views of the smaller scene holds out
    exactly those (as many as its split has places for) -> {"views", "heldout_source_names"}.
    Rewrites the scene's scene.json; its images stay."""
    scene = Scene.load(root)
    train, held = split_views(len(scene.frames), heldout_every)
    if not 1 <= views <= len(train):
        raise FactoryError(f"--views {views}: {root.name} trains on {len(train)} views; give 1 to {len(train)}")
    keep = [train[round(k)] for k in np.linspace(0, len(train) - 1, views)]
    order = []
    while keep:
        if heldout_every and len(order) % heldout_every == 0:     # a place split_views holds out
            if not held:
                raise FactoryError(f"--views {views}: {root.name} holds out too few views for {views} training views")
            order.append(held.pop(0))
        else:
            order.append(keep.pop(0))
    scene.frames = [scene.frames[i] for i in order]
    scene.save()
    kept_held = split_views(len(scene.frames), heldout_every)[1]
    return {"views": views, "heldout_source_names": [scene.frames[i].source_name for i in kept_held]}


def real_scene(kind: str, work: Path, steps: int, device: str) -> dict:
    root, added = add_real(kind, work)
    if root is None:
        return added
    cfg = preset("cpu", [f"fit.steps={steps}"])      # space model: the capture's kind (auto)
    report = fit_scene(root, cfg, progress=False, device=device)
    return {"steps": steps, "seconds": report.seconds, "heldout_psnr": report.heldout_psnr,
            "heldout_views": len(report.heldout_views),
            "warp_ratios": [rounded_ratio(r) for r in warp_ratio_check(load_nerf(root, device), Scene.load(root))]}


def rounded_ratio(ratio: float) -> float | None:
    """A warp ratio (factory.triplets.gates.warp_ratio) for the JSON line: 3 decimals; None when
    undefined (no AO-confident center pixel seen by a warped side view)."""
    return round(ratio, 3) if math.isfinite(ratio) else None


def triplet_config(height: int, width: int, base: TripletConfig | None = None) -> TripletConfig:
    """`base`'s triplet settings (default: the default ones) at height x width, with the disparity
    range (pixels of base's width) scaled to this width, as configs/triplets-default.yaml asks:
    the same stereo geometry at every size (unscaled, a 192-wide sheet got median disparities up
    to a third of its width)."""
    base = base or TripletConfig()
    scale = width / base.width
    return dataclasses.replace(base, height=height, width=width,
                               disparity_range=tuple(d * scale for d in base.disparity_range))


def job_triplets() -> TripletConfig:
    """configs/job-real.yaml's triplet settings."""
    with tempfile.TemporaryDirectory() as tmp:
        return load_job(JOB_REAL, tmp).workers.triplets


def gated_triplets(root: Path, renderer, height: int, width: int, count: int, seed: int,
                   base: TripletConfig | None = None) -> tuple[list[dict], dict]:
    """`count` triplets of the scene at root that pass the quality gate of `base` (default: the
    default settings), rendered as a scene worker renders them (triplet_config at height x
    width) -> (records, figures
    {"triplets", "rejected", "seconds_per_triplet", "error"}); error: the worker's one line when
    max_attempts renders in a row failed the gate (records then holds those made before)."""
    worker = SceneWorker(root, triplet_config(height, width, base), seed=seed, renderer=renderer)
    records, error = [], None
    try:
        for _ in range(count):
            records.append(worker.next_triplet())
    except FactoryError as e:
        error = str(e)
    stats = worker.stats()
    return records, {"triplets": stats["rendered"], "rejected": stats["rejected"],
                     "seconds_per_triplet": stats["seconds_per_triplet"] and round(stats["seconds_per_triplet"], 2),
                     "error": error}


def job_labels(root: Path, renderer, count: int, seed: int) -> dict:
    """`count` renders of the scene at root at configs/job-real.yaml's triplet settings (size,
    disparity range, quality gate with its photometric check) -> {"kept", "rejected": {reason:
    n}}: how many of a real job's renders become labels, and why the others do not."""
    config = job_triplets()
    scene, rng = Scene.load(root), np.random.default_rng(seed)
    kept, rejected = 0, {}
    for _ in range(count):
        record, reason = sample_triplet(renderer, scene, rng, config)
        if record is None:
            rejected[reason] = rejected.get(reason, 0) + 1
        else:
            kept += 1
    return {"job": str(JOB_REAL.relative_to(ROOT)), "size": format_size((config.height, config.width)),
            "max_warp_ratio": config.max_warp_ratio, "kept": kept, "rejected": rejected}


def contact_sheet(name: str, records: list[dict], folder: Path) -> dict:
    """One PNG of the triplets (nsf.report.triplet_figure: a row per triplet of left, center,
    right, disparity, AO) at folder/NAME.png, re-encoded with a 256-colour palette when larger
    than SHEET_MAX_BYTES -> {"path", "bytes"}. The palette is dithered (Floyd-Steinberg): a plain
    palette turns smooth disparity ramps into bands that look like depth edges."""
    from PIL import Image
    from nsf.report import triplet_figure
    folder.mkdir(parents=True, exist_ok=True)
    path = triplet_figure({f"{name} #{i + 1}": [r] for i, r in enumerate(records)}, folder / f"{name}.png")
    if path.stat().st_size > SHEET_MAX_BYTES:
        with Image.open(path) as image:
            rgb = image.convert("RGB")
        rgb.quantize(palette=rgb.quantize(256), dither=Image.Dither.FLOYDSTEINBERG).save(path, optimize=True)
    return {"path": str(path), "bytes": path.stat().st_size}


def budget_scene(name: str, work: Path, budget: float, device: str, sheets: Path | None,
                 overrides: list[str], labels: int = 0, views: int = 0) -> dict:
    """Add (and with `views` subsample: subsample_views), fit for `budget` wall seconds (cpu preset
    + overrides, fit.max_seconds), time one 256x512 triplet, optionally draw a sheet of 4 small
    triplets and count `labels` renders at the real job's settings -> the scene's figures."""
    print(f"nerf.py: {name}: adding", file=sys.stderr, flush=True)
    root, out = add_real(name, work)
    if root is None:
        return out
    config = preset("cpu", [*overrides, f"fit.max_seconds={budget}"])
    if views:
        out["subsampled"] = subsample_views(root, views, config.fit.heldout_every)
    print(f"nerf.py: {name}: fitting for {budget:g} s", file=sys.stderr, flush=True)
    report = fit_scene(root, config, progress=False, device=device)
    space = report.space
    held = report.heldout or {}
    out.update(capture_kind=space["kind"], view_spread_deg=space.get("view_spread_deg"),
               space={key: space[key] for key in SECTION},
               views=report.train_views + len(report.heldout_views), fit_status=report.status,
               fit_wall_seconds=report.wall_seconds, fit_seconds=report.seconds, steps=report.steps,
               target_steps=report.target_steps,
               train_psnr=report.psnr_curve[-1]["train_psnr"] if report.psnr_curve else None,
               heldout_psnr=report.heldout_psnr,
               heldout_psnr_exposure_matched=held.get("psnr_exposure_matched"),
               heldout_views=len(report.heldout_views), heldout_pixels_evaluated=held.get("pixels_evaluated"),
               heldout_pixels_total=held.get("pixels_total"))
    print(f"nerf.py: {name}: {report.steps} steps, held-out {report.heldout_psnr} dB; rendering",
          file=sys.stderr, flush=True)
    renderer = load_nerf(root, device)
    sampled = dataclasses.replace(job_triplets(), max_warp_ratio=0.0)   # the job's geometry; ratios measured, not gated
    records, timed = gated_triplets(root, renderer, 256, 512, 1, seed=0, base=sampled)
    out["triplet_256x512"] = {**timed, "triplets_per_s": timed["seconds_per_triplet"] and round(1 / timed["seconds_per_triplet"], 4),
                              "warp_ratio": [rounded_ratio(warp_ratio(r)) for r in records]}
    if sheets is not None:
        records, made = gated_triplets(root, renderer, *SHEET_HW, SHEET_TRIPLETS, seed=1, base=sampled)
        out["sheet"] = {**made, "size": format_size(SHEET_HW), "warp_ratios": [rounded_ratio(warp_ratio(r)) for r in records],
                        **(contact_sheet(name, records, sheets) if records else {})}
    if labels:
        out["labels"] = job_labels(root, renderer, labels, seed=2)
    return out


def real_budget(args) -> dict:
    """The --real mode's JSON figures."""
    result = {"benchmark": "nerf", "mode": "real", "device": args.device, "torch_threads": torch.get_num_threads(),
              "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
              "budget_s": args.budget, "preset": "cpu", "overrides": args.set, "views": args.views or None,
              "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "load_before": [round(x, 2) for x in os.getloadavg()], "scenes": {}}
    sheets = Path(args.sheets) if args.sheets else None
    start = time.perf_counter()
    if args.jobs > 1:
        result["jobs"] = args.jobs
        result["scenes"] = scenes_in_parallel(args)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(args.workspace) if args.workspace else Path(tmp)
            for name in args.scenes:
                result["scenes"][name] = budget_scene(name, work, args.budget, args.device, sheets, args.set, args.labels,
                                                     args.views)
                print(f"nerf.py: {name}: {json.dumps(result['scenes'][name])}", file=sys.stderr, flush=True)
    result["wall_seconds"] = round(time.perf_counter() - start, 1)
    result["load_after"] = [round(x, 2) for x in os.getloadavg()]
    return result


def scenes_in_parallel(args) -> dict:
    """--jobs N: each scene by a child `nerf.py --real --scenes NAME` (the same settings, its
    own process and thread settings from the environment; its stderr passes through), N at a
    time, in the order given -> {scene: its figures}; {"error"} for a child that failed."""
    common = ["--real", "--budget", str(args.budget), "--device", args.device, "--labels", str(args.labels),
              "--views", str(args.views)]
    common += [f"--set={kv}" for kv in args.set]
    common += ["--sheets", args.sheets] if args.sheets else []
    common += ["--workspace", args.workspace] if args.workspace else []
    waiting, running, out = list(args.scenes), {}, {}
    while waiting or running:
        while waiting and len(running) < args.jobs:
            name = waiting.pop(0)
            running[name] = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), *common, "--scenes", name],
                                             stdout=subprocess.PIPE, text=True)     # stderr: its progress, live
        time.sleep(1.0)
        for name, child in list(running.items()):
            if child.poll() is None:
                continue
            lines = child.communicate()[0].strip().splitlines()
            if child.returncode == 0 and lines:
                out[name] = json.loads(lines[-1])["scenes"][name]
            else:
                out[name] = {"error": f"nerf.py --scenes {name} exited with {child.returncode} (its stderr above)"}
            del running[name]
    return {name: out[name] for name in args.scenes}


def triplets_per_second(renderer, scene: Scene, sizes_hw, count: int) -> dict:
    out = {}
    rng = np.random.default_rng(0)
    for h, w in sizes_hw:
        cfg = triplet_config(h, w)
        start, made = time.perf_counter(), 0
        for _ in range(count):
            record, _reason = sample_triplet(renderer, scene, rng, cfg)
            made += record is not None
        out[format_size((h, w))] = round(made / (time.perf_counter() - start), 4)
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")
    ap.add_argument("--steps", type=int, default=400, help="fixed step budget for fern and fox")
    ap.add_argument("--synth-steps", type=int, default=600)
    ap.add_argument("--eval-every", type=int, default=50)
    ap.add_argument("--triplets", type=int, default=2, help="triplets rendered per size")
    ap.add_argument("--quick", action="store_true", help="synthetic scene only")
    ap.add_argument("--real", action="store_true", help="the real captures for a wall budget each, instead of the rest")
    ap.add_argument("--budget", type=float, default=300.0, help="--real: fit wall seconds per scene (fit.max_seconds)")
    ap.add_argument("--scenes", default=",".join(REAL_SCENES), help="--real: comma-separated scenes (default: all ten)")
    ap.add_argument("--sheets", default=None, help="--real: folder for one contact sheet PNG per scene")
    ap.add_argument("--labels", type=int, default=0, metavar="N",
                    help="--real: count N renders per scene at configs/job-real.yaml's triplet settings (kept, rejected by reason)")
    ap.add_argument("--workspace", default=None, help="--real: keep the fitted scenes in DIR/scenes")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="--real: fit N scenes at a time, each in its own process (give each one thread: OMP_NUM_THREADS=1)")
    ap.add_argument("--views", type=int, default=0, metavar="N",
                    help="--real: fit on N of each capture's training views (its held-out views kept); 0: all")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="--real: change the cpu preset (repeatable), e.g. --set encoder.resolution=256")
    args = ap.parse_args(argv)
    args.scenes = [n for n in args.scenes.split(",") if n]
    unknown = [n for n in args.scenes if n not in REAL_SCENES]
    if unknown or not args.scenes:
        ap.error(f"--scenes {','.join(unknown)}: use some of {','.join(REAL_SCENES)}")
    if args.labels < 0:
        ap.error(f"--labels {args.labels}: give a number of renders, 0 or more")
    if args.views < 0:
        ap.error(f"--views {args.views}: give a number of training views, 1 or more (0: all)")
    if args.jobs < 1:
        ap.error(f"--jobs {args.jobs}: give a number of processes, 1 or more")
    if args.budget <= 0:
        ap.error(f"--budget {args.budget:g}: give a positive number of seconds")
    try:
        preset("cpu", args.set)
    except ConfigError as e:
        ap.error(str(e))
    return args


def fixed_steps(args) -> dict:
    """The default mode's JSON figures: the procedural room, then fern and fox unless --quick."""
    result = {"benchmark": "nerf", "device": args.device, "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scene = make_scene(work / "room", "room", layout="room", n_views=24, width=64, height=48, seed=1)
        cfg = preset("tiny", [f"fit.steps={args.synth_steps}", f"fit.eval_every={args.eval_every}",
                              f"fit.log_every={args.eval_every}"])
        report = fit_scene(scene.root, cfg, progress=False, device=args.device)
        result["synth"] = {"preset": "tiny", "size": "64x48", "views": 24, "steps": args.synth_steps,
                           "seconds_to_25db": seconds_to(report, 25.0), "seconds": report.seconds,
                           "heldout_psnr": report.heldout_psnr}
        renderer = load_nerf(scene.root, args.device)
        result["render"] = rays_per_second(renderer, scene, args.device)
        result["triplets_per_s"] = triplets_per_second(renderer, scene, [(256, 512), (384, 768)], args.triplets)
        if not args.quick:
            for kind in ("fern", "fox"):
                result[kind] = real_scene(kind, work, args.steps, args.device)
    return result


def main() -> int:
    args = parse_args()
    args.device = resolve_device(args.device)
    result = real_budget(args) if args.real else fixed_steps(args)
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if args.device.startswith("cuda"):
        result["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2 ** 20, 1)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
