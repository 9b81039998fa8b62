"""The local-mode job's learner step rate at several CPU thread counts, in one run; one JSON line.

What `nsf run CONFIG --local --threads N` does, in this process: the scenes are prepared (made,
fitted, with one thread) first and not timed; then, for each repeat and each setting in turn (interleaved, so
that a change of the machine's load hits every setting alike), torch and OpenCV get N threads
(nsf.threads.apply_threads) and the job trains for `--seconds` wall seconds from its first step
on a fresh buffer. "default" is the count torch picks by itself in this process (run it without
$OMP_NUM_THREADS, which would set that default). Per setting: learner steps/s after the first
step (the median over repeats, and every repeat) and process CPU seconds per step (all threads,
the whole run). load_before / load_after: the 1-minute load average (`uptime`), with the cores
this process may use. Usage: python benchmarks/threads.py [--threads 1,2,default] [--seconds S]
[--repeats R] [--set k=v ...]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/ holds files named like the packages (buffer.py): import those from the repository root.
_HERE = Path(__file__).resolve().parent
ROOT = _HERE.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(ROOT)]

import torch  # noqa: E402

from nsf.job.scenes import prepare_scenes  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402
from nsf.threads import apply_threads, available_cores  # noqa: E402

TORCH_DEFAULT = torch.get_num_threads()   # before anything sets it


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "job-tiny.yaml"))
    parser.add_argument("--threads", default="1,2,default",
                        help="comma-separated thread counts; 'default' = torch's own choice (default 1,2,default)")
    parser.add_argument("--seconds", type=float, default=20.0, help="training seconds per run (default 20)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per setting, interleaved (default 2)")
    parser.add_argument("--workspace", type=Path, help="default: a temporary folder")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    settings = [s.strip() for s in args.threads.split(",") if s.strip()]
    workspace = args.workspace or Path(tempfile.mkdtemp(prefix="nsf-bench-threads-"))
    overrides = args.overrides + ["learner.steps=1000000", "learner.checkpoint_every=1000000", "learner.image_every=0",
                                  "runtime.status_every=1000", f"runtime.max_seconds={args.seconds}"]
    with contextlib.redirect_stdout(sys.stderr):   # progress lines; stdout carries the JSON line only
        out = measure(args, settings, workspace, overrides)
    if args.workspace is None:
        shutil.rmtree(workspace, ignore_errors=True)
    print(json.dumps(out))


def measure(args, settings: list[str], workspace: Path, overrides: list[str]) -> dict:
    from nsf.job.local import run_local
    apply_threads(1)
    prepare_scenes(load_job(args.config, workspace, overrides), workspace)
    out = {"config": str(args.config), "seconds_per_run": args.seconds, "repeats": args.repeats,
           "cores": available_cores(), "torch_default_threads": TORCH_DEFAULT,
           "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"), "load_before": os.getloadavg()[0]}
    runs: dict[str, list[dict]] = {s: [] for s in settings}
    for repeat in range(args.repeats):
        for setting in settings:
            threads = apply_threads(TORCH_DEFAULT if setting == "default" else int(setting))
            config = load_job(args.config, workspace, overrides + [f"name=threads-{setting}-{repeat}"])
            cpu = time.process_time()
            summary = run_local(config, workspace)
            cpu = time.process_time() - cpu
            trained = summary["seconds"] - summary["first_step_seconds"]
            runs[setting].append({"threads": threads, "steps": summary["steps"],
                                  "steps_per_s": (summary["steps"] - 1) / trained,
                                  "cpu_s_per_step": cpu / summary["steps"], "load": os.getloadavg()[0]})
            print(f"threads {setting} ({threads}): {runs[setting][-1]}", file=sys.stderr, flush=True)
    out["load_after"] = os.getloadavg()[0]
    out["settings"] = {s: {"threads": r[0]["threads"],
                           "steps_per_s": statistics.median(x["steps_per_s"] for x in r),
                           "cpu_s_per_step": statistics.median(x["cpu_s_per_step"] for x in r),
                           "runs": r} for s, r in runs.items()}
    return out


if __name__ == "__main__":
    main()
