"""Worker control on Ray: the resources a worker actor asks for, starting and stopping worker
actors, and why a pending one waits (what of its demand the cluster cannot give now)."""
from __future__ import annotations

import time

import ray

from nsf.job.cluster.actors import WorkerActor, get, worker_name
from nsf.job.node_check import versions
from nsf.jobconfig import JobConfig

STOP_SECONDS = 30.0       # how long stopping workers may take before they are killed


def worker_demand(config: JobConfig, resources: dict | None = None) -> dict:
    """Ray resources one worker actor asks for: {name: amount} ("CPU", "GPU", custom ones)."""
    w = config.workers
    demand = {"CPU": w.num_cpus, "GPU": w.num_gpus, **(resources if resources is not None else w.resources)}
    return {name: float(amount) for name, amount in demand.items() if amount}


def start_worker(hub, config: JobConfig, job: dict, scene: str, root: str, index: int,
                 resources: dict | None = None) -> str:
    """Create worker actor `scene#index` (detached, restarted by Ray) in the job's namespace,
    rendering the scene at `root` (a folder its node sees, or the URL of the scene stored for
    it: nsf.job.shared_scenes), registered with the hub as pending until it starts -> its worker
    id. It checks its node against this process's versions (nsf.job.node_check)."""
    w = config.workers
    worker_id = f"{scene}#{index}"
    get(hub.expect_worker.remote(worker_id, scene, worker_demand(config, resources)))
    ray.remote(WorkerActor).options(
        name=worker_name(worker_id), namespace=config.runtime.namespace, lifetime="detached",
        num_cpus=w.num_cpus, num_gpus=w.num_gpus,
        resources=dict(resources if resources is not None else w.resources), max_restarts=w.max_restarts,
        max_task_retries=3, max_concurrency=2,
    ).remote(worker_id, scene, str(root), job, index, versions())
    return worker_id


def shortfall(demand: dict) -> str | None:
    """What of `demand` ({resource: amount}) the cluster cannot give now, as "needs 0.5 CPU, 0
    free on the cluster" (free: summed over the nodes); None when all of it is free."""
    free, total = ray.available_resources(), ray.cluster_resources()
    short = [f"{amount:g} {name}, {free.get(name, 0.0):g} free on the cluster"
             + ("" if total.get(name) else f" (no node has {name})")
             for name, amount in sorted(demand.items()) if free.get(name, 0.0) < amount - 1e-9]
    return "needs " + "; ".join(short) if short else None


def waiting_for(worker_id: str, demand: dict, namespace: str) -> str:
    """Why pending worker `worker_id` (asking for `demand`) has not started."""
    try:
        ray.get_actor(worker_name(worker_id), namespace=namespace)
    except ValueError:
        return "its actor is gone (it failed while starting: see the Ray worker logs)"
    return shortfall(demand) or "its resources are free: Ray is still starting its process"


def job_stats(hub, namespace: str) -> dict:
    """JobHub.job_stats() with the reason each pending worker waits ("waiting": waiting_for)."""
    stats = get(hub.job_stats.remote())
    for worker_id, w in stats["workers"]["per_worker"].items():
        if w["state"] == "pending":
            w["waiting"] = waiting_for(worker_id, w["demand"], namespace)
    return stats


def kill_actor(name: str, namespace: str) -> None:
    """Kill the named actor of `namespace`, if there is one."""
    try:
        ray.kill(ray.get_actor(name, namespace=namespace))
    except ValueError:
        pass


def stop_workers(hub, namespace: str, scene: str | None = None, timeout: float = STOP_SECONDS) -> list[str]:
    """Ask the workers (of `scene`) to stop, wait until they did (or `timeout`), kill their actors
    (in `namespace`)."""
    ids = get(hub.stop_workers.remote(scene))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        table = get(hub.worker_table.remote())
        if all(table.get(i, {}).get("state") in ("exited", "failed", None) or not table[i]["alive"] for i in ids):
            break
        time.sleep(0.2)
    for i in ids:
        kill_actor(worker_name(i), namespace)
    return ids


def wait_placed(hub, namespace: str, ids: list[str], timeout: float) -> dict[str, str]:
    """Wait up to `timeout` s until the workers `ids` started -> {worker id: what it waits for}
    of those still pending."""
    deadline = time.monotonic() + timeout
    while True:
        table = get(hub.worker_table.remote())
        pending = [i for i in ids if table[i]["state"] == "pending"]
        if not pending or time.monotonic() >= deadline:
            break
        time.sleep(0.5)
    return {i: waiting_for(i, table[i]["demand"], namespace) for i in pending}
