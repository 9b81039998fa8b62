"""The streaming job in local and in Ray mode, same config, measured in one run; prints one JSON line.

Scenes are prepared (made, fitted) first and not timed. Then the job runs `--steps` learner steps
in local mode (one process: render k triplets, train one step) and in Ray mode on a Ray started
here with `--cpus` CPUs (workers, coordinator and learner as actors, rendering concurrently with
training). Per mode: triplets/s produced (buffer inserts / job seconds), learner steps/s,
data-wait fraction (time the learner waited for batches / its step time), job seconds and the
seconds until the first learner step. ray_init_s is the cost of starting Ray itself; the Ray
mode's first_step_s adds starting the actors (processes importing torch, opening the store).
ratios: ray / local (both modes only). Usage: python benchmarks/job.py [--config C] [--steps N]
[--cpus C] [--modes local,ray] [--set k=v ...]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/ holds files named like the packages (buffer.py): import those from the repository root.
_HERE = Path(__file__).resolve().parent
ROOT = _HERE.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(ROOT)]

from nsf.job.scenes import prepare_scenes  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402


def figures(summary: dict) -> dict:
    lr = summary["learner"]
    seconds = summary["seconds"]
    return {"triplets_per_s": summary["inserts"] / seconds, "steps_per_s": summary["steps"] / seconds,
            "data_wait_fraction": lr["data_wait_fraction"], "seconds": seconds,
            "first_step_s": summary["first_step_seconds"], "steps": summary["steps"], "inserts": summary["inserts"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "job-tiny.yaml"))
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the Ray instance started here")
    parser.add_argument("--workspace", type=Path, help="default: a temporary folder")
    parser.add_argument("--modes", default="local,ray", help="comma-separated: local, ray or both")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    args.modes = [m for m in args.modes.split(",") if m]
    if not args.modes or set(args.modes) - {"local", "ray"}:
        parser.error(f"--modes {','.join(args.modes)}: choose local, ray or local,ray")
    workspace = args.workspace or Path(tempfile.mkdtemp(prefix="nsf-bench-job-"))
    overrides = args.overrides + [f"learner.steps={args.steps}", f"learner.checkpoint_every={args.steps}",
                                  "learner.image_every=0", "runtime.status_every=1000", "runtime.dashboard=false",
                                  f"runtime.num_cpus={args.cpus}"]
    with contextlib.redirect_stdout(sys.stderr):   # progress lines; stdout carries the JSON line only
        out = measure(args, workspace, overrides)
    if args.workspace is None:
        shutil.rmtree(workspace, ignore_errors=True)
    print(json.dumps(out))


def measure(args, workspace: Path, overrides: list[str]) -> dict:
    base = load_job(args.config, workspace, overrides)
    prepare_scenes(base, workspace)
    out = {"config": str(args.config), "steps": args.steps, "cpus": args.cpus, "scenes": len(base.scenes),
           "sample": [base.buffer.height, base.buffer.width], "renderer": base.workers.renderer}
    if "local" in args.modes:
        from nsf.job.local import run_local
        local = load_job(args.config, workspace, overrides + ["name=bench-local"])
        out["local"] = figures(run_local(local, workspace))
    if "ray" not in args.modes:
        return out
    import ray
    from nsf.job.cluster.runtime import run_ray
    remote = load_job(args.config, workspace, overrides + ["name=bench-ray"])
    t0 = time.perf_counter()
    ray.init(num_cpus=args.cpus, include_dashboard=False, namespace=remote.runtime.namespace, log_to_driver=False,
             _temp_dir=str(workspace / "ray"))
    out["ray_init_s"] = time.perf_counter() - t0
    out["ray"] = figures(run_ray(remote, workspace))
    ray.shutdown()
    if "local" in out:
        out["ratios"] = {key: out["ray"][key] / out["local"][key] if out["local"][key] else None
                         for key in ("triplets_per_s", "steps_per_s", "first_step_s")}
    return out


if __name__ == "__main__":
    main()
