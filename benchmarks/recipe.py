"""Recipe search at small scale: the demo's learner settings against one change at a time, on one
fixed buffer.

Every run trains the network of `--job`'s learner section (configs/job-demo.yaml: the `tiny`
RAFT-Stereo at 1/4 resolution (`tiny-quarter`), row I, lr 2e-3 after a warm-up over a tenth of
the budget, crop [96, 192] (height, width), batch 2, 8 GRU iterations) from
scratch on a copy of `--buffer`, then scores it on Motorcycle and the first `--middlebury-limit`
Middlebury 2001-2006 pairs at `--eval-scale` of their resolution (ablation.scores). The runs:
- baseline: the job's learner as it is, once per `--seeds` (their spread is the seed noise);
- one row per `--vary KEY=VALUE` (a TrainConfig key, `nsf train --set` syntax, e.g.
  lr=0.001, crop=[64,128], iters=12, batch_size=4; YAML reads 1e-3 as a string, write 0.001
  or 1.0e-3): the baseline at the first seed with that one value changed.
  These train for `--seconds` of steps, the one-cycle lr spanning that budget (as the demo's
  runtime.max_seconds does), so a cheaper step buys more steps; or, with `--steps N`, exactly
  N steps each (on a loaded machine a time budget buys whatever steps the load leaves);
- subset=N per `--subsets`: the baseline on a fixed set of N of the buffer's triplets (taken
  scene by scene in turn) at equal learner steps: `--subset-steps` steps (0: --steps, else
  the steps the first baseline run did), the one-cycle spanning them; a value at or above the buffer's size
  trains on all of it.

One JSON line per run on stdout ({"run", "overrides", "subset", "steps", "trained_seconds",
"cpu_seconds" (this process's, training only), "wall_seconds", "samples_per_s", dataset:
{"bad2", "epe"}, "load": [1, 5, 15 min averages at its end]}), first the untrained network
(the floor: the job's network as the first seed builds it); a markdown table of every run on
stderr at the end, with the baseline's spread over its seeds.

    OMP_NUM_THREADS=1 NSF_TORCH_THREADS=1 .venv/bin/python benchmarks/recipe.py \\
        [--buffer nsf-demo/workspace/buffers/demo] [--seconds 150] [--seeds 0,1] [--vary lr=0.001 ...] \\
        [--subsets 16,48,117] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.ablation import copied_buffer, scores, train_on_buffer  # noqa: E402
from buffer import Store  # noqa: E402
from learner.config import TrainConfig  # noqa: E402
from learner.models import build_model  # noqa: E402
from nsf.demo import DemoConfig, eval_datasets  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402

VARY = ("lr=0.001", "lr=0.004", "crop=[64,128]", "iters=6", "iters=12", "batch_size=1", "batch_size=4")


@dataclass(frozen=True)
class Run:
    """One row of the search. overrides: TrainConfig KEY=VALUE changes from the baseline.
    subset: train on this many of the buffer's triplets (None: all of it, for the time
    budget; else at the subset step count)."""

    name: str
    overrides: tuple[str, ...] = ()
    subset: int | None = None


def grid(seeds: list[int], vary: list[str], subsets: list[int]) -> list[Run]:
    """The runs in order: a baseline per seed, one per `vary` change (first seed), one per subset
    size (first seed). A change may not name the seed (the baseline rows vary it)."""
    for change in vary:
        if "=" not in change or change.split("=", 1)[0].strip() in ("", "seed"):
            raise ValueError(f"--vary {change!r}: expected KEY=VALUE of a TrainConfig key other than seed")
    first = f"seed={seeds[0]}"
    runs = [Run(f"baseline seed {s}", (f"seed={s}",)) for s in seeds]
    runs += [Run(change, (first, change)) for change in vary]
    runs += [Run(f"subset={n}", (first,), subset=n) for n in subsets]
    return runs


def learner_config(job: Path, overrides: tuple[str, ...], steps: int | None) -> TrainConfig:
    """The job's learner with `overrides`; logging trimmed (no images, one checkpoint at the end).
    steps: train exactly this many (None: the job's step cap, the time budget ends the run)."""
    config = load_job(job, ROOT, [f"learner.{o}" for o in overrides]).learner
    steps = steps or config.steps
    return replace(config, steps=steps, checkpoint_every=steps, log_every=10, image_every=0)


def subset_buffer(parts: list[tuple[str, int]], url: str) -> str:
    """A new store at `url` holding, for each (source, n) of `parts`, n of the source's triplets
    taken one scene after another in turn (slot order within a scene), so each scene keeps its
    share -> url. The sources have one size (height, width)."""
    chosen = []
    for source, n in parts:
        store = Store.open(source, read_only=True)
        by_scene: dict[str, list[int]] = {}
        for slot, meta in enumerate(store.read_meta_rows()):
            if isinstance(meta, dict):
                by_scene.setdefault(meta["scene"], []).append(slot)
        queues = list(by_scene.values())
        chosen += [(store, q[i]) for i in range(max(map(len, queues))) for q in queues if i < len(q)][:n]
    target = Store.create(url, len(chosen), chosen[0][0].height, chosen[0][0].width)
    for new_slot, (store, slot) in enumerate(chosen):
        arrays, meta = store.read_slot(slot)
        target.write_slot(new_slot, arrays, dict(meta, slot=new_slot))  # same arrays: its checksums hold
    return url


def run_one(run: Run, args, url: str, work: Path, datasets: dict, subset_steps: int) -> dict:
    """Train and score one run on the buffer at `url` (its subset copied under `work`) -> its JSON entry."""
    steps = subset_steps if run.subset is not None else args.steps
    config = learner_config(args.job, run.overrides, steps)
    if run.subset is not None:
        url = subset_buffer([(url, run.subset)], str(work / f"subset-{run.subset}"))
    cpu = time.process_time()
    learner, _ = train_on_buffer(config, url, work / f"run-{len(list(work.glob('run-*')))}",
                                 budget_seconds=None if steps else args.seconds)
    entry = {"run": run.name, "overrides": list(run.overrides), "subset": run.subset, "steps": learner.steps_done,
             "trained_seconds": round(learner.trained_seconds, 1), "cpu_seconds": round(time.process_time() - cpu, 1),
             "samples_per_s": round(learner.steps_done * config.batch_size / max(learner.trained_seconds, 1e-9), 2)}
    return entry | scores(learner.model, datasets, args.eval_scale) | {"load": [round(v, 2) for v in os.getloadavg()]}


def table(entries: list[dict], datasets: list[str]) -> str:
    """Markdown: one line per run, then the baseline's spread (max - min bad-2 over its seeds)."""
    head = ["run", "steps", "trained s"] + [f"{d} {k}" for d in datasets for k in ("bad-2 %", "EPE px")]
    head.append("load 1 min")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in entries:
        cells = [e["run"], str(e["steps"]), f"{e['trained_seconds']:.0f}"]
        cells += [f"{e[d]['bad2']:.1f} | {e[d]['epe']:.2f}" for d in datasets] + [f"{e['load'][0]:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    base = [e for e in entries if e["run"].startswith("baseline")]
    if len(base) > 1:
        spread = ", ".join(f"{d} {max(e[d]['bad2'] for e in base) - min(e[d]['bad2'] for e in base):.1f}"
                           for d in datasets)
        lines.append(f"\nbaseline spread over {len(base)} seeds (bad-2 points): {spread}")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--buffer", type=Path, default=ROOT / "nsf-demo" / "workspace" / "buffers" / "demo",
                        help="the fixed buffer, copied (default: the one `make demo` leaves)")
    parser.add_argument("--job", type=Path, default=ROOT / "configs" / "job-demo.yaml",
                        help="job YAML whose learner section is the baseline")
    parser.add_argument("--seconds", type=float, default=150.0, help="training budget per run (seconds of steps)")
    parser.add_argument("--seeds", type=lambda s: [int(v) for v in s.split(",")], default=[0, 1],
                        help="comma-separated seeds of the baseline runs; the other runs use the first")
    parser.add_argument("--vary", action="append", default=None, metavar="KEY=VALUE",
                        help=f"one run per change, repeatable; '' for none (default: {' '.join(VARY)})")
    parser.add_argument("--subsets", type=lambda s: [int(v) for v in s.split(",") if v], default=[16, 48, 117],
                        help="comma-separated triplet counts of the fixed-subset runs ('' for none)")
    parser.add_argument("--steps", type=int, default=None,
                        help="train every baseline and change run exactly this many steps instead of --seconds "
                             "(a budget the machine's load cannot move)")
    parser.add_argument("--subset-steps", type=int, default=0,
                        help="steps of each subset run (0: as many as the first baseline run did)")
    parser.add_argument("--eval-scale", type=float, default=0.5)
    parser.add_argument("--middlebury-limit", type=int, default=10, help="first N Middlebury pairs")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run: 3 s budgets, one seed, one change, a subset of 4, tiny evaluation")
    args = parser.parse_args(argv)
    if args.quick:
        args.seconds, args.seeds, args.vary, args.subsets = 3.0, [0], ["crop=[64,128]"], [4]
        args.eval_scale, args.middlebury_limit = 0.2, 1
    args.vary = list(VARY) if args.vary is None else [v for v in args.vary if v]      # --vary '': none
    if (not args.seeds or any(n < 1 for n in args.subsets) or args.subset_steps < 0 or args.seconds <= 0
            or (args.steps is not None and args.steps < 1)):
        parser.error("need a seed, subsets >= 1, --subset-steps >= 0, --seconds > 0 and --steps >= 1")
    try:
        args.runs = grid(args.seeds, args.vary, args.subsets)
    except ValueError as e:
        parser.error(str(e))
    return args


def main() -> None:
    args = parse_args()
    for run in args.runs:                                     # a bad override fails here, before any training
        learner_config(args.job, run.overrides, None)
    datasets = eval_datasets(DemoConfig(middlebury_limit=args.middlebury_limit))
    entries = []
    with tempfile.TemporaryDirectory(prefix="nsf-recipe-") as tmp:
        work = Path(tmp)
        url = copied_buffer(args.buffer, work)
        torch.manual_seed(args.seeds[0])                      # the Learner's seeding before it builds the model
        floor = {"run": "untrained", "overrides": [], "subset": None, "steps": 0, "trained_seconds": 0.0,
                 "cpu_seconds": 0.0, "wall_seconds": 0.0, "samples_per_s": 0.0}
        entries.append(floor | scores(build_model(learner_config(args.job, (), None).model), datasets, args.eval_scale)
                       | {"load": [round(v, 2) for v in os.getloadavg()]})
        print(json.dumps(entries[-1]), flush=True)
        subset_steps = args.subset_steps or args.steps
        for run in args.runs:
            start = time.perf_counter()
            entries.append(run_one(run, args, url, work, datasets, subset_steps))
            entries[-1]["wall_seconds"] = round(time.perf_counter() - start, 1)  # training, subset copy and eval
            subset_steps = subset_steps or entries[-1]["steps"]               # the first baseline's
            print(json.dumps(entries[-1]), flush=True)
    print(table(entries, list(datasets)), file=sys.stderr)


if __name__ == "__main__":
    main()
