"""Loss ablation at small scale (the paper's Tab. 1 rows A, C, F, I) on one fixed buffer.

The buffer is filled once, then the `tiny` RAFT-Stereo is trained from the same seed for the
same number of steps with each loss row and evaluated on the same real pairs (Motorcycle, and
Middlebury 2001-2006 when ../shared/data exists), at `--eval-scale` of their resolution
(predictions resized to the GT and scaled by gt_W / pred_W):
- A: 2-view photometric (center -> right only);
- C: triplet photometric (per-pixel min over the left and right reconstructions);
- F: NeRF disparity, AO-thresholded (no photometric term);
- I: the full NS loss (AO-weighted NeRF disparity + complementary triplet photometric).
`--confidence ao,warp` trains each row with a disparity term once per label confidence
(learner.config.LossConfig.confidence; "ao" is the paper's), reported as ROW:CONFIDENCE for
confidences other than "ao". The untrained network (same seed) is the floor. The paper's ordering on real data is I best,
A worst; at this scale the ordering shows what a few CPU minutes give, not the paper's figures.

Buffer: `--buffer PATH` copies an existing one (e.g. nsf-demo/workspace/buffers/demo, the
demo's NeRF triplets); otherwise two procedural scenes (exact poses) get a tiny NeRF each (or,
with `--renderer exact` and in `--quick` runs, their exact ray caster) and `--samples`
triplets are rendered from them.

Prints a table (stderr) and one JSON line (stdout):
    {"benchmark": "ablation", "steps", "confidences", "buffer": {...}, "rows": {row: {dataset:
     {"bad2", "epe"}, "train_seconds"}}, "untrained": {...},
     "ordering": {dataset: "I<F<C<A" (best first, by bad-2)}}

    .venv/bin/python benchmarks/ablation.py [--steps 150] [--buffer PATH] [--confidence ao,warp] [--quick]
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import get_args

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from buffer import BufferConfig, Coordinator, Store, Writer  # noqa: E402
from learner.config import LOSS_ROWS, AugmentConfig, Confidence, LossConfig, TrainConfig  # noqa: E402
from learner.evaluate import evaluate, model_predictor  # noqa: E402
from learner.models import build_model  # noqa: E402
from learner.train import Learner  # noqa: E402
from nsf.demo import DemoConfig, eval_datasets  # noqa: E402
from nsf.job.parts import fixed_coordinator, open_learner_source, open_worker  # noqa: E402
from nsf.jobconfig import WorkersConfig  # noqa: E402
from nsf.sizes import parse_size  # noqa: E402

ROWS = ("A", "C", "F", "I")


def procedural_buffer(work: Path, args) -> str:
    """Two procedural scenes, a tiny NeRF each (or their exact ray caster), args.samples
    triplets -> the buffer's url."""
    from factory.nerf import NerfConfig, fit_scene
    from factory.scenes.synth import make_scene
    from factory.triplets.config import TripletConfig
    from nsf.config import load, resolve_preset
    height, width = args.scene_hw
    nerf = load(NerfConfig, resolve_preset("tiny", "nerf"), [f"fit.steps={args.nerf_steps}"])
    triplets = TripletConfig(height=args.buffer_hw[0], width=args.buffer_hw[1],
                             disparity_range=tuple(args.disparity_range), min_ao_fraction=0.0)
    url = str(work / "buffer")
    store = Store.create(url, args.samples, args.buffer_hw[0], args.buffer_hw[1])
    coordinator = Coordinator(BufferConfig(url=url, capacity=args.samples, height=args.buffer_hw[0],
                                           width=args.buffer_hw[1], min_fill=0), store)
    writer = Writer(store, coordinator)
    workers = []
    for k, layout in enumerate(("room", "forward")):
        root = work / "scenes" / layout
        make_scene(root, layout, layout=layout, n_views=args.views, width=width, height=height, seed=k)
        if args.renderer == "nerf":
            fit_scene(root, nerf, progress=False)
        workers.append(open_worker(root, triplets, WorkersConfig(renderer=args.renderer, device="cpu"), f"{layout}#0"))
    for i in range(args.samples):
        writer.write(workers[i % len(workers)].next_triplet())
    coordinator.close()
    return url


def copied_buffer(source: Path, work: Path) -> str:
    if not (source / "zarr.json").is_file():
        raise SystemExit(f"ablation: {source} is not a buffer (no zarr.json); pass WORKSPACE/buffers/NAME")
    url = str(work / "buffer")
    shutil.copytree(source, url)
    return url


def train_row(row: str | None, confidence: str, url: str, run_dir: Path, args) -> tuple[torch.nn.Module, float]:
    """The tiny network trained `args.steps` steps with loss row `row` and label confidence
    `confidence` (row None: untrained)."""
    if row is None:
        torch.manual_seed(args.seed)                  # the Learner's seeding before it builds the model
        return build_model("tiny"), 0.0
    eraser = (max(1, args.crop_hw[0] // 8), max(2, args.crop_hw[0] // 4))
    config = TrainConfig(model="tiny", iters=8, batch_size=2, crop=args.crop_hw, lr=args.lr,
                         steps=max(1, args.steps), checkpoint_every=max(1, args.steps),
                         log_every=max(1, args.steps // 20), image_every=0, seed=args.seed, loss_row=row,
                         loss=LossConfig(confidence=confidence), augment=AugmentConfig(eraser_size=eraser))
    learner, seconds = train_on_buffer(config, url, run_dir)
    return learner.model, seconds


def train_on_buffer(config: TrainConfig, url: str, run_dir: Path,
                    budget_seconds: float | None = None) -> tuple[Learner, float]:
    """A Learner run to config.steps (or to `budget_seconds` of steps, the one-cycle spanning
    whichever ends first) on the fixed buffer at `url`, sampled from config.seed -> (the
    finished Learner, wall seconds of its run)."""
    coordinator = fixed_coordinator(url, config.batch_size, config.seed)
    source = open_learner_source(coordinator.store, coordinator, config.batch_size, prefetch=1)
    learner = Learner(config, source, run_dir, budget_seconds=budget_seconds)
    start = time.perf_counter()
    try:
        learner.run()
    finally:
        seconds = time.perf_counter() - start
        source.close()
        learner.close()
        coordinator.close()
    return learner, seconds


def scores(model: torch.nn.Module, datasets: dict, scale: float) -> dict[str, dict[str, float]]:
    """{dataset: {"bad2" (%), "epe" (px)}} of `model` at its test iterations, on each of
    `datasets` (name -> samples) at `scale` of their resolution."""
    predict = model_predictor(model, iters=model.config.test_iters)
    out = {}
    for name, samples in datasets.items():
        figures = evaluate(predict, samples, name=name, scale=scale)["all"]
        out[name] = {"bad2": round(figures["bad2"], 2), "epe": round(figures["epe"], 3)}
    return out


def buffer_info(url: str) -> dict:
    store = Store.open(url, read_only=True)
    scenes: dict[str, int] = {}
    for meta in store.read_meta_rows():
        if isinstance(meta, dict):
            scenes[meta["scene"]] = scenes.get(meta["scene"], 0) + 1
    return {"samples": sum(scenes.values()), "size": [store.height, store.width], "scenes": scenes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150, help="training steps per row (same for every row)")
    parser.add_argument("--lr", type=float, default=4e-4,
                        help="peak learning rate (one-cycle schedule; the demo's 2e-3 suits >= 500 steps, "
                             "at 150 steps it overshoots: every row worse than untrained)")
    parser.add_argument("--rows", default=",".join(ROWS), help="comma-separated rows of learner.config.LOSS_ROWS")
    parser.add_argument("--confidence", default="ao",
                        help="comma-separated label confidences (LossConfig.confidence: ao, warp, ao-warp); "
                             "rows without a disparity term (A, C) run once")
    parser.add_argument("--buffer", type=Path, default=None, help="copy this existing buffer instead of rendering one")
    parser.add_argument("--samples", type=int, default=32, help="triplets rendered into a new buffer")
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--scene-size", dest="scene_hw", type=parse_size, default=(180, 240), metavar="WxH")
    parser.add_argument("--nerf-steps", type=int, default=300)
    parser.add_argument("--renderer", choices=("nerf", "exact"), default="nerf",
                        help="render the new buffer with fitted tiny NeRFs or the exact ray caster (AO = 1)")
    parser.add_argument("--buffer-size", dest="buffer_hw", type=parse_size, default=(112, 224), metavar="WxH")
    parser.add_argument("--disparity-range", type=float, nargs=2, default=[3.0, 28.0])
    parser.add_argument("--crop", dest="crop_hw", type=parse_size, default=(96, 192), metavar="WxH")
    parser.add_argument("--eval-scale", type=float, default=0.5)
    parser.add_argument("--middlebury-limit", type=int, default=None, help="first N Middlebury pairs only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="a smoke run: tiny sizes and budgets")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.samples, args.views, args.nerf_steps = 3, 6, 8, 40
        args.scene_hw, args.buffer_hw, args.crop_hw = (120, 160), (64, 128), (64, 128)
        args.disparity_range, args.eval_scale, args.middlebury_limit = [2.0, 12.0], 0.2, 2
        args.renderer = "exact"
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    confidences = [c.strip() for c in args.confidence.split(",") if c.strip()]
    unknown = sorted(set(rows) - set(LOSS_ROWS)) + sorted(set(confidences) - set(get_args(Confidence)))
    if unknown:
        raise SystemExit(f"ablation: unknown row or confidence {', '.join(unknown)} (rows: {', '.join(LOSS_ROWS)}; "
                         f"confidences: {', '.join(get_args(Confidence))})")
    runs = [(row, c) for row in rows for c in confidences if c == "ao" or LOSS_ROWS[row].proxy is not None]
    datasets = eval_datasets(DemoConfig(middlebury_limit=args.middlebury_limit))
    out = {"benchmark": "ablation", "steps": args.steps, "confidences": confidences, "eval_scale": args.eval_scale,
           "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory(prefix="nsf-ablation-") as tmp:
        work = Path(tmp)
        start = time.perf_counter()
        url = copied_buffer(args.buffer, work) if args.buffer else procedural_buffer(work, args)
        out["buffer"] = dict(buffer_info(url), source=str(args.buffer) if args.buffer else f"procedural ({args.renderer})",
                             seconds=round(time.perf_counter() - start, 1))
        results: dict[str, dict] = {}
        for row, confidence in [(None, "ao")] + runs:
            key = row if confidence == "ao" else f"{row}:{confidence}"
            model, seconds = train_row(row, confidence, url, work / f"run-{row}-{confidence}", args)
            results[key or "untrained"] = {"train_seconds": round(seconds, 1)} | scores(model, datasets, args.eval_scale)
    out["untrained"] = results.pop("untrained")
    out["rows"] = results
    out["ordering"] = {name: "<".join(sorted(results, key=lambda r: results[r][name]["bad2"])) for name in datasets}
    header = f"{'row':<14}" + "".join(f"{name + ' bad-2 %':>30}{'EPE px':>9}" for name in datasets) + f"{'train s':>9}"
    print(header, file=sys.stderr)
    for row, entry in [("untrained", out["untrained"])] + list(results.items()):
        cells = "".join(f"{entry[name]['bad2']:>30.2f}{entry[name]['epe']:>9.2f}" for name in datasets)
        print(f"{row:<14}{cells}{entry['train_seconds']:>9.1f}", file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
