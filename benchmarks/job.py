"""The streaming job in local and in Ray mode, same config, measured in one run; prints one JSON line.

Scenes are prepared (made, fitted) first and not timed. Then the job runs `--steps` learner steps
in local mode (one process: render k triplets, train one step) and in Ray mode on a Ray started
here with `--cpus` CPUs (workers, coordinator and learner as actors, rendering concurrently with
training). Per mode: triplets/s produced (buffer inserts / job seconds), learner steps/s,
data-wait fraction (time the learner waited for batches / its step time), job seconds and the
seconds until the first learner step. ray_init_s is the cost of starting Ray itself; the Ray
mode's first_step_s adds starting the actors (processes importing torch, opening the store).
ratios: ray / local (both modes only).

Mode ray-s3 is the Ray mode of a cluster without a shared disk (README "A cluster"): the buffer,
the run folder and the scenes on an S3-compatible server started here (moto's, on 127.0.0.1),
the code shipped as the job's runtime_env; besides its figures, the bytes stored per scene (what
a worker fetches: the files its renderer reads), the seconds from attaching one more procedural
scene (`synth:attached`, once the learner has stepped) to its first triplet in the buffer, and
ratios_s3: ray-s3 / ray. Its Ray is started afresh (the runtime_env is set per job), and all of
it runs on this machine, so "far" here is a loopback hop.

Usage: python benchmarks/job.py [--config C] [--steps N] [--cpus C] [--modes local,ray,ray-s3]
[--set k=v ...]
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
    if not args.modes or set(args.modes) - {"local", "ray", "ray-s3"}:
        parser.error(f"--modes {','.join(args.modes)}: choose from local, ray, ray-s3 (comma-separated)")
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
    import ray
    from nsf.job.cluster.runtime import run_ray
    if "ray" in args.modes:
        remote = load_job(args.config, workspace, overrides + ["name=bench-ray"])
        t0 = time.perf_counter()
        ray.init(num_cpus=args.cpus, include_dashboard=False, namespace=remote.runtime.namespace,
                 log_to_driver=False, _temp_dir=str(workspace / "ray"))
        out["ray_init_s"] = time.perf_counter() - t0
        out["ray"] = figures(run_ray(remote, workspace))
        ray.shutdown()
    if "ray-s3" in args.modes:
        out["ray_s3"] = measure_s3(args, workspace, overrides)
    for name in ("ray", "ray_s3"):
        base = "local" if name == "ray" else "ray"
        if name in out and base in out:
            out[f"ratios{'' if name == 'ray' else '_s3'}"] = {
                key: out[name][key] / out[base][key] if out[base][key] else None
                for key in ("triplets_per_s", "steps_per_s", "first_step_s")}
    return out


def measure_s3(args, workspace: Path, overrides: list[str]) -> dict:
    """The Ray mode with runtime.storage on a local S3 server and the code shipped; an attach
    timed from a thread while the job runs -> figures + scene_bytes + attach_to_first_triplet_s."""
    import threading

    import ray
    import s3fs
    from moto.server import ThreadedMotoServer

    from factory.triplets.worker import renderer_files
    from nsf.job.cluster.attach import attach_scene, live_stats
    from nsf.job.cluster.runtime import run_ray
    import logging
    logging.getLogger("werkzeug").setLevel(logging.ERROR)          # the server's request log
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        options = {"endpoint_url": f"http://{host}:{port}", "key": "bench", "secret": "bench"}
        s3fs.S3FileSystem(**options, skip_instance_cache=True).mkdir("bench")
        inline = ", ".join(f"{k}: {v}" for k, v in options.items())
        config = load_job(args.config, workspace, overrides + [
            "name=bench-s3", "runtime.storage=s3://bench/nsf", f"buffer.storage_options={{{inline}}}",
            "runtime.ship_code=true", "runtime.dashboard=false"])
        roots = prepare_scenes(config, workspace)
        sizes = {name: sum((root / f).stat().st_size for f in renderer_files(config.workers.renderer))
                 for name, root in roots.items()}
        attached: dict = {}

        def attach_when_training() -> None:
            namespace = config.runtime.namespace
            while True:
                time.sleep(0.5)
                try:
                    if ray.is_initialized() and live_stats(None, namespace)["learner"].get("steps", 0) >= 1:
                        break
                except Exception:  # noqa: BLE001 - the job's hub is not up yet
                    continue
            began = time.perf_counter()
            attach_scene("synth:attached", workspace, None, namespace, wait=600)
            while live_stats(None, namespace)["scenes"].get("attached", {}).get("count", 0) < 1:
                time.sleep(0.2)
            attached["seconds"] = time.perf_counter() - began

        thread = threading.Thread(target=attach_when_training, daemon=True)
        thread.start()
        result = figures(run_ray(config, workspace))
        thread.join(timeout=1)
        ray.shutdown()
        return result | {"scene_bytes": sizes, "attach_to_first_triplet_s": attached.get("seconds")}
    finally:
        server.stop()


if __name__ == "__main__":
    main()
