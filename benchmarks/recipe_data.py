"""The recipe table of issue 33: which training data — procedural scenes, real captures, or a mix
of both — gives the better network at equal learner steps.

Each `--data NAME=JOB:PER_SCENE` fills a fixed buffer WORK/buffers/NAME with PER_SCENE triplets
of every scene of JOB (a job YAML: its scenes are added, made and fitted in `--workspace` as `nsf
run` does it, then rendered with the job's worker and triplet settings at its buffer size, one
scene after another in turn; a scene whose worker gives up is left out, said on stderr). `--set
NAME:KEY=VALUE` overrides a setting of --data NAME's job (e.g. the label confidence). Each
`--mix NAME=A+B` is a buffer of the same size as A holding half of A's triplets and half of B's
(scene by scene in turn, recipe.subset_buffer). Then, for every buffer (or those `--train` names) and every `--seeds` seed,
the learner of `--job` (its learner section; default configs/job-real.yaml, the demo's learner)
trains exactly `--steps` steps from scratch, its checkpoint kept in WORK/runs/NAME-sSEED, and is
scored by `nsf eval` at its defaults (`--scale auto`, the preset's test iterations) on Motorcycle,
Middlebury 2001-2006 (35 pairs) and Teddy-H; each score's command is printed with it and its
--json kept beside the run.

Resumable: a buffer finished before (WORK/buffers/NAME.json says what it holds), a run
finished before (its result.json) and a score kept before (its eval-DATASET.json) are kept; a
buffer or run cut short is made again from nothing. One JSON line per (data, seed) on stdout
({"data", "seed", "steps", "trained_seconds", "cpu_seconds", dataset: {"bad2", "epe",
"command"}, "load"}), also written to WORK/results.jsonl; a markdown table with the
mean and spread over the seeds on stderr at the end.

    OMP_NUM_THREADS=1 NSF_TORCH_THREADS=1 .venv/bin/python benchmarks/recipe_data.py \\
        --workspace WS --work DIR --steps 1500 --seeds 0,1 \\
        --data procedural=configs/job-procedural.yaml:80 --data real=configs/job-real.yaml:48 \\
        --mix mix=real+procedural
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.ablation import train_on_buffer  # noqa: E402
from benchmarks.recipe import learner_config, subset_buffer  # noqa: E402
from buffer import Coordinator, Store, Writer  # noqa: E402
from buffer.config import BufferConfig  # noqa: E402
from factory.errors import FactoryError  # noqa: E402
from nsf.job.parts import open_worker  # noqa: E402
from nsf.job.scenes import prepare_scenes, scene_group  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "stereo"
DATASETS = {"motorcycle": "motorcycle",
            "middlebury-35": f"middlebury-legacy:{SHARED / 'middlebury-2001-2006' / 'manifest.json'}",
            "teddy-h": f"middlebury:{SHARED / 'middlebury-2014-teddy-H'}"}


def stored(url: str) -> int:
    """Triplets committed in the store at `url`."""
    return sum(isinstance(m, dict) for m in Store.open(url, read_only=True).read_meta_rows())


def made(url: str, make) -> None:
    """Run `make()` unless the buffer at `url` was finished before (its `url`.json written after
    it): a buffer cut short is made again from nothing."""
    marker = Path(f"{url}.json")
    if marker.is_file():
        return
    shutil.rmtree(url, ignore_errors=True)
    written = make()
    marker.write_text(json.dumps(written))
    print(f"recipe_data: {url}: {written}", file=sys.stderr, flush=True)


def fill(job: Path, workspace: Path, per_scene: int, url: str, overrides: list[str]) -> dict[str, int]:
    """`per_scene` triplets of each of the job's scenes (ready as `nsf run` makes them; the job
    with `overrides`, KEY=VALUE as `nsf run --set` takes them) into a new store at `url`, one
    scene after another in turn -> {scene: triplets written}."""
    config = load_job(job, workspace, overrides)
    roots = prepare_scenes(config, workspace)
    buffer = config.buffer
    store = Store.create(url, per_scene * len(roots), buffer.height, buffer.width)
    coordinator = Coordinator(BufferConfig(url=url, capacity=store.capacity, height=store.height,
                                           width=store.width, min_fill=0), store)
    writer = Writer(store, coordinator)
    workers = {name: open_worker(root, scene_group(config, name).triplets, config.workers, f"{name}#0")
               for name, root in roots.items()}
    written = dict.fromkeys(roots, 0)
    try:
        for _ in range(per_scene):
            for name in list(workers):
                try:
                    record = workers[name].next_triplet()
                except FactoryError as e:                  # its renders keep failing the gates
                    print(f"recipe_data: {name} left out of {url} after {written[name]} triplets: {e}", file=sys.stderr)
                    del workers[name]
                    continue
                writer.write(record)
                written[name] += 1
    finally:
        coordinator.close()
    return written


def mixed(sources: dict[str, str], url: str) -> dict[str, int]:
    """A store at `url` of the first source's size, half of it from each of the two sources
    -> {source name: triplets taken}."""
    size = stored(next(iter(sources.values())))
    counts = dict(zip(sources, (size // 2, size - size // 2)))
    subset_buffer([(sources[name], n) for name, n in counts.items()], url)
    return counts


def evaluate(run_dir: Path, dataset: str, out: Path, limit: int = 0) -> dict:
    """`nsf eval` at its defaults of the run's checkpoint on `dataset` (its first `limit` pairs;
    0: all) -> {"bad2", "epe", "command"}."""
    command = [sys.executable, "-m", "nsf", "eval", "--model", str(run_dir), "--dataset", DATASETS[dataset],
               "--threads", "1", "--json", str(out)] + (["--limit", str(limit)] if limit else [])
    if not out.is_file():
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    figures = json.loads(out.read_text())["all"]
    shown = " ".join(c if c != sys.executable else "nsf" for c in command[2:] if c != "-m")
    return {"bad2": round(figures["bad2"], 2), "epe": round(figures["epe"], 3), "command": shown}


def run_one(name: str, url: str, seed: int, args) -> dict:
    """Train the job's learner `args.steps` steps at `seed` on the buffer at `url`, then score it."""
    run_dir = args.work / "runs" / f"{name}-s{seed}"
    config = learner_config(args.job, (f"seed={seed}",), args.steps)
    entry = {"data": name, "seed": seed}
    done = run_dir / "result.json"
    if done.is_file():
        entry |= json.loads(done.read_text())
    else:
        shutil.rmtree(run_dir, ignore_errors=True)          # a run cut short starts again
        cpu = time.process_time()
        learner, _ = train_on_buffer(config, url, run_dir)
        entry |= {"steps": learner.steps_done, "trained_seconds": round(learner.trained_seconds, 1),
                  "cpu_seconds": round(time.process_time() - cpu, 1)}
        done.write_text(json.dumps({k: entry[k] for k in ("steps", "trained_seconds", "cpu_seconds")}))
    for dataset in DATASETS:
        entry[dataset] = evaluate(run_dir, dataset, run_dir / f"eval-{dataset}.json", args.eval_limit)
    return entry | {"load": [round(v, 2) for v in os.getloadavg()]}


def table(entries: list[dict]) -> str:
    """Markdown: one line per (data, seed), then per data the mean over its seeds."""
    head = ["data", "seed", "steps", "trained s"] + [f"{d} bad-2 % / EPE px" for d in DATASETS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in entries:
        cells = [e["data"], str(e["seed"]), str(e["steps"]), f"{e['trained_seconds']:.0f}"]
        lines.append("| " + " | ".join(cells + [f"{e[d]['bad2']:.1f} / {e[d]['epe']:.2f}" for d in DATASETS]) + " |")
    for name in dict.fromkeys(e["data"] for e in entries):
        rows = [e for e in entries if e["data"] == name]
        cells = [f"**{name}, mean of {len(rows)}**", "", "", ""]
        for d in DATASETS:
            values = [e[d]["bad2"] for e in rows]
            cells.append(f"**{sum(values) / len(values):.1f}** (spread {max(values) - min(values):.1f})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path, required=True, help="where the jobs' scenes are made and fitted")
    parser.add_argument("--work", type=Path, required=True, help="buffers, runs and results.jsonl (kept: resumable)")
    parser.add_argument("--data", action="append", default=[], metavar="NAME=JOB:PER_SCENE")
    parser.add_argument("--mix", action="append", default=[], metavar="NAME=A+B")
    parser.add_argument("--job", type=Path, default=ROOT / "configs" / "job-real.yaml",
                        help="job YAML whose learner section every run trains")
    parser.add_argument("--set", action="append", default=[], metavar="NAME:KEY=VALUE", dest="sets",
                        help="an override of --data NAME's job (as nsf run --set), e.g. real:workers.triplets.spread_scale=1")
    parser.add_argument("--train", default="", help="comma-separated buffer names to train and score (default: all)")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seeds", type=lambda s: [int(v) for v in s.split(",")], default=[0, 1])
    parser.add_argument("--eval-limit", type=int, default=0, help="score only each dataset's first N pairs (0: all)")
    args = parser.parse_args(argv)
    args.fills, args.mixes = {}, {}
    for value in args.data:
        name, _, rest = value.partition("=")
        job, _, count = rest.rpartition(":")
        if not (name and job and count.isdigit() and int(count) > 0):
            parser.error(f"--data {value!r}: expected NAME=JOB:PER_SCENE, e.g. real=configs/job-real.yaml:48")
        args.fills[name] = (Path(job), int(count))
    for value in args.mix:
        name, _, parts = value.partition("=")
        a, _, b = parts.partition("+")
        if not name or a not in args.fills or b not in args.fills:
            parser.error(f"--mix {value!r}: expected NAME=A+B of two --data names ({', '.join(args.fills)})")
        args.mixes[name] = (a, b)
    args.overrides = {name: [] for name in args.fills}
    for value in args.sets:
        name, _, override = value.partition(":")
        if name not in args.fills or "=" not in override:
            parser.error(f"--set {value!r}: expected NAME:KEY=VALUE of a --data name ({', '.join(args.fills)})")
        args.overrides[name].append(override)
    args.train = [n for n in args.train.split(",") if n] or list(args.fills) + list(args.mixes)
    unknown = set(args.train) - set(args.fills) - set(args.mixes)
    if unknown:
        parser.error(f"--train {','.join(sorted(unknown))}: not a --data or --mix name")
    if not args.fills or args.steps < 1 or not args.seeds:
        parser.error("need a --data, --steps >= 1 and a seed")
    return args


def main() -> None:
    args = parse_args()
    (args.work / "buffers").mkdir(parents=True, exist_ok=True)
    buffers = {}
    for name, (job, per_scene) in args.fills.items():
        url = buffers[name] = str(args.work / "buffers" / name)
        made(url, lambda: fill(job, args.workspace, per_scene, url, args.overrides[name]))
    for name, (a, b) in args.mixes.items():
        url = buffers[name] = str(args.work / "buffers" / name)
        made(url, lambda: mixed({a: buffers[a], b: buffers[b]}, url))
    entries = []
    with open(args.work / "results.jsonl", "w") as log:
        for name in args.train:
            for seed in args.seeds:
                url = buffers[name]
                entries.append(run_one(name, url, seed, args))
                print(json.dumps(entries[-1]), flush=True)
                log.write(json.dumps(entries[-1]) + "\n")
                log.flush()
    print(table(entries), file=sys.stderr)


if __name__ == "__main__":
    main()
