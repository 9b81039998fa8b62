"""NeRF benchmark: prints one JSON line of figures.

- synth: seconds of fitting until the held-out PSNR first reaches 25 dB on a procedural room
  (tiny preset, held-out PSNR checked every `--eval-every` steps; fitting time only);
- fern (LLFF) and fox (transforms.json): held-out PSNR after a fixed step budget (cpu preset,
  contracted space);
- rays/s of the same fitted model rendered with the occupancy grid and densely (the ratio is
  the figure), in the same run;
- triplets/s at 512x256 and 768x384 through factory.triplets when it exists;
- peak memory (process RSS; CUDA allocator peak when on a GPU).

Usage: python benchmarks/nerf.py [--device cpu|cuda] [--steps N] [--quick]
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"

from common.device import resolve_device  # noqa: E402
from factory.nerf import NerfConfig, fit_scene, load_nerf  # noqa: E402
from factory.nerf.render import image_rays, march_rays, render_rays  # noqa: E402
from factory.scene import Scene  # noqa: E402
from factory.synth import make_scene  # noqa: E402
from factory.triplets import training_view_ratios  # noqa: E402
from nsf.config import load, resolve_preset  # noqa: E402
from nsf.sizes import format_size  # noqa: E402


def preset(name: str, overrides: list[str]) -> NerfConfig:
    return load(NerfConfig, resolve_preset(name, "nerf"), overrides)


def seconds_to(report: dict, target: float) -> float | None:
    for row in report["psnr_curve"]:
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


def real_scene(kind: str, work: Path, steps: int, device: str) -> dict:
    from factory import importers
    root = work / kind
    if kind == "fern":
        src = DATA / "scenes" / "fern"
        if not src.exists():
            return {"skipped": f"{src} missing"}
        importers.import_llff(src, root, "fern")
    else:
        src = DATA / "scenes" / "fox" / "transforms.json"
        if not src.exists():
            return {"skipped": f"{src} missing"}
        importers.import_transforms(src, root, "fox")
    cfg = preset("cpu", [f"fit.steps={steps}"])      # space model: the capture's kind (auto)
    report = fit_scene(root, cfg, progress=False, device=device)
    return {"steps": steps, "seconds": report["seconds"], "heldout_psnr": report["heldout_psnr"],
            "heldout_views": len(report["heldout_views"]),
            "warp_ratios": [[round(r, 3) for r in pair]
                            for pair in training_view_ratios(load_nerf(root, device), Scene.load(root))]}


def triplets_per_second(renderer, scene: Scene, sizes_hw, count: int) -> dict:
    try:
        from factory.triplets import TripletConfig, sample_triplet
    except ImportError as e:
        return {"missing": f"factory.triplets not importable ({e})"}
    out = {}
    rng = np.random.default_rng(0)
    for h, w in sizes_hw:
        cfg = TripletConfig(height=h, width=w)
        start, made = time.perf_counter(), 0
        for _ in range(count):
            record, _reason = sample_triplet(renderer, scene, rng, cfg)
            made += record is not None
        out[format_size((h, w))] = round(made / (time.perf_counter() - start), 4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")
    ap.add_argument("--steps", type=int, default=400, help="fixed step budget for fern and fox")
    ap.add_argument("--synth-steps", type=int, default=600)
    ap.add_argument("--eval-every", type=int, default=50)
    ap.add_argument("--triplets", type=int, default=2, help="triplets rendered per size")
    ap.add_argument("--quick", action="store_true", help="synthetic scene only")
    args = ap.parse_args()
    args.device = resolve_device(args.device)
    result = {"benchmark": "nerf", "device": args.device, "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scene = make_scene(work / "room", "room", layout="room", n_views=24, width=64, height=48, seed=1)
        cfg = preset("tiny", [f"fit.steps={args.synth_steps}", f"fit.eval_every={args.eval_every}",
                              f"fit.log_every={args.eval_every}"])
        report = fit_scene(scene.root, cfg, progress=False, device=args.device)
        result["synth"] = {"preset": "tiny", "size": "64x48", "views": 24, "steps": args.synth_steps,
                           "seconds_to_25db": seconds_to(report, 25.0), "seconds": report["seconds"],
                           "heldout_psnr": report["heldout_psnr"]}
        renderer = load_nerf(scene.root, args.device)
        result["render"] = rays_per_second(renderer, scene, args.device)
        result["triplets_per_s"] = triplets_per_second(renderer, scene, [(256, 512), (384, 768)], args.triplets)
        if not args.quick:
            for kind in ("fern", "fox"):
                result[kind] = real_scene(kind, work, args.steps, args.device)
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if args.device.startswith("cuda"):
        result["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2 ** 20, 1)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
