"""The attach client: `nsf attach`, `nsf detach` and `nsf stats --address` on a running Ray job,
found by its hub actor's name in the job's namespace."""
from __future__ import annotations

from pathlib import Path

from nsf.config import from_dict
from nsf.errors import JobError
from nsf.job.cluster.actors import code_env, find_hub, get
from nsf.job.cluster.workers import STOP_SECONDS, job_stats, start_worker, stop_workers, wait_placed
from nsf.job.connection import connect
from nsf.job.scenes import parse_entry, prepare_scene
from nsf.job.shared_scenes import scene_locations
from nsf.jobconfig import JobConfig


def attach_scene(entry: str, workspace: str | Path, address: str | None, namespace: str, workers: int = 1,
                 resources: dict | None = None, wait: float = 30.0) -> tuple[list[str], dict[str, str]]:
    """Add `workers` workers of scene `entry` to the running job (made/added/fitted first if
    needed, with the job's settings) and wait up to `wait` s until they started -> (their worker
    ids, {worker id: what it waits for} of those still pending: Ray starts them when it can)."""
    connect(address, namespace)
    hub = find_hub(namespace)
    job = get(hub.job_config.remote())
    config = from_dict(JobConfig, job)
    if config.runtime.ship_code:          # the new workers run this checkout's code, as the driver's do
        connect(address, namespace, runtime_env=code_env(config))
        hub = find_hub(namespace)
    scene = parse_entry(entry)
    root = scene_locations(config, {scene.name: prepare_scene(scene, workspace, config)})[scene.name]
    table = get(hub.worker_table.remote())
    # fresh indices: reusing a detached worker's id would count as its restart
    first = 1 + max((int(i.rsplit("#", 1)[1]) for i, w in table.items() if w["scene"] == scene.name), default=-1)
    ids = [start_worker(hub, config, job, scene.name, root, i, resources) for i in range(first, first + workers)]
    return ids, wait_placed(hub, namespace, ids, wait)


def detach_scene(name: str, address: str | None, namespace: str, timeout: float = STOP_SECONDS) -> list[str]:
    """Stop every worker of scene `name` after its current triplet -> their worker ids. Its
    samples stay in the buffer until eviction replaces them."""
    connect(address, namespace)
    hub = find_hub(namespace)
    table = get(hub.worker_table.remote())
    if not any(w["scene"] == name for w in table.values()):
        scenes = sorted({w["scene"] for w in table.values()})
        raise JobError(f"scene {name!r} has no workers in the running job (scenes: {', '.join(scenes) or 'none'})")
    return stop_workers(hub, namespace, name, timeout)


def live_stats(address: str | None, namespace: str) -> dict:
    """job_stats() of the running job."""
    connect(address, namespace)
    return job_stats(find_hub(namespace), namespace)
