"""Ray mode: the job's plain objects as Ray actors.

- ``coordinator``: a named, detached `HubActor` (a JobHub: the job registry, answering the
  buffer Coordinator's methods by forwarding them to its coordinator) in the job's namespace
  (default ``nsf``); `nsf attach`, `nsf detach` and `nsf stats --address` find it with
  ``ray.get_actor``. It exports the job's Ray metrics. Ray restarts it whenever its
  process dies: it rebuilds the index from the store, takes on the leases of writes in flight
  (Coordinator.commit), issues versions of a new generation (never a (slot, version) the hub
  before it leased), takes on the worker registry and learner figures kept in the buffer's
  snapshot (JobHub), and the workers rejoin with their next heartbeat.
- ``worker:<scene>#<i>``: a named, detached `WorkerActor` per scene worker, restarted by Ray
  (max_restarts) when its process dies; its constructor starts the render loop on a thread, so
  a restarted worker resumes producing by itself. It writes samples straight into the Zarr
  store with buffer.Writer; only slot ids, versions and summaries go through Ray.
- the `LearnerActor` (a GPU when the cluster has one) reads batches with buffer.Reader and
  trains in chunks the driver asks for, so the driver can stop it between chunks. When its
  process dies the driver starts a new one from the newest checkpoint (runtime.learner_max_restarts).
The driver is nsf.job.driver.drive over a `RayRuntime`.
Every argument crossing Ray is a plain value (configs as dicts), never a pickled object of ours.
"""
from __future__ import annotations

import os
import sys
import threading
import time
import uuid
from pathlib import Path

import ray
from ray.exceptions import RayActorError, RayTaskError

from buffer import BufferConfig, Reader, RecordRejected, Store, Writer
from common.device import resolve_device
from common.errors import UserError
from nsf.config import from_dict, to_dict
from nsf.errors import JobError
from nsf.job.common import Ticker, run_dir, status_line, worker_seed
from nsf.job.connection import connect
from nsf.job.driver import drive
from nsf.job.hub import JobHub
from nsf.job.learning import CheckedSource, LearnerMeter, latest_checkpoint
from nsf.job.run_lock import RunLock
from nsf.job.scenes import parse_entry, prepare_scene, prepare_scenes
from nsf.job.validate import check_job
from nsf.jobconfig import JobConfig
from nsf.threads import actor_threads, apply_threads

HUB_NAME = "coordinator"
CHUNK_SECONDS = 1.0       # learner training time per driver round trip
METRICS_SECONDS = 2.0     # period of the hub's metrics export
STOP_SECONDS = 30.0       # how long stopping workers may take before they are killed


def worker_name(worker_id: str) -> str:
    return f"worker:{worker_id}"


def get(ref, timeout: float | None = None):
    """ray.get, re-raising a remote user error (bad config, damaged store...) as itself."""
    try:
        return ray.get(ref, timeout=timeout)
    except RayTaskError as e:
        if isinstance(e.cause, UserError):
            raise e.cause from None
        raise


# -- connecting --------------------------------------------------------------------------------

def find_hub(namespace: str):
    """The running job's coordinator actor, or JobError."""
    try:
        return ray.get_actor(HUB_NAME, namespace=namespace)
    except ValueError:
        raise JobError(f"no running job in Ray namespace {namespace!r} (no actor {HUB_NAME!r}); "
                       f"start one with `nsf run CONFIG`") from None


class HubProxy:
    """The hub actor as blocking calls: the coordinator's remote API (`buffer.remote.
    CoordinatorAPI`, what buffer.Writer / Reader and the learner's source call) and the worker
    registry calls a worker actor makes."""

    def __init__(self, handle) -> None:
        self.handle = handle

    # -- buffer.remote.CoordinatorAPI --------------------------------------------------------
    def lease(self, scene: str, timeout: float | None = None) -> list[int] | None:
        return get(self.handle.lease.remote(scene, timeout=timeout))

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        return get(self.handle.commit.remote(slot, version, summary))

    def commit_lease(self, slot: int, version: int, summary: dict, scene: str) -> list:
        return get(self.handle.commit_lease.remote(slot, version, summary, scene))

    def abort(self, slot: int, version: int) -> bool:
        return get(self.handle.abort.remote(slot, version))

    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        return get(self.handle.sample.remote(batch_size, timeout=timeout))

    def report_reads(self, failed: list[list[int]]) -> None:
        return get(self.handle.report_reads.remote(failed))

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        return get(self.handle.report_rejected.remote(scene, count, reason))

    def is_current(self, slot: int, version: int) -> bool:
        return get(self.handle.is_current.remote(slot, version))

    def stats(self) -> dict:
        return get(self.handle.stats.remote())

    def index_table(self) -> list[list]:
        return get(self.handle.index_table.remote())

    # -- the worker registry (JobHub) ------------------------------------------------------------
    def register_worker(self, worker_id: str, scene: str, info: dict) -> int:
        return get(self.handle.register_worker.remote(worker_id, scene, info))

    def heartbeat(self, worker_id: str, stats: dict) -> bool | None:
        return get(self.handle.heartbeat.remote(worker_id, stats))

    def worker_failed(self, worker_id: str, message: str) -> None:
        return get(self.handle.worker_failed.remote(worker_id, message))

    def worker_exited(self, worker_id: str) -> None:
        return get(self.handle.worker_exited.remote(worker_id))


# -- actors ------------------------------------------------------------------------------------

class HubActor(JobHub):
    """JobHub that also answers the buffer coordinator's remote API (`buffer.remote.
    CoordinatorAPI`: what Writer, Reader and BufferSource call through HubProxy), each call
    passed to the job's Coordinator (`self.buffer`), and exports Ray metrics every
    METRICS_SECONDS."""

    def __init__(self, buffer: dict, job: dict, run_id: str) -> None:
        super().__init__(from_dict(BufferConfig, buffer), job, run_id)
        from nsf.job.metrics import JobMetrics
        self.metrics = JobMetrics(str(job.get("name")))
        self._quit = threading.Event()
        threading.Thread(target=self._export, name="nsf-metrics", daemon=True).start()

    def _export(self) -> None:
        while not self._quit.wait(METRICS_SECONDS):
            self.metrics.update(self.job_stats())

    def ping(self) -> int:
        return os.getpid()

    def close(self) -> None:
        self._quit.set()
        super().close()

    # -- buffer.remote.CoordinatorAPI, on the job's Coordinator ---------------------------------
    def lease(self, scene: str, timeout: float | None = None) -> list[int] | None:
        return self.buffer.lease(scene, timeout=timeout)

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        return self.buffer.commit(slot, version, summary)

    def commit_lease(self, slot: int, version: int, summary: dict, scene: str) -> list:
        return self.buffer.commit_lease(slot, version, summary, scene)

    def abort(self, slot: int, version: int) -> bool:
        return self.buffer.abort(slot, version)

    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        return self.buffer.sample(batch_size, timeout=timeout)

    def report_reads(self, failed: list[list[int]]) -> None:
        return self.buffer.report_reads(failed)

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        return self.buffer.report_rejected(scene, count, reason)

    def is_current(self, slot: int, version: int) -> bool:
        return self.buffer.is_current(slot, version)

    def stats(self) -> dict:
        return self.buffer.stats()

    def index_table(self) -> list[list]:
        return self.buffer.index_table()


class WorkerActor:
    """One scene worker: renders triplets of its scene and writes them into the buffer until
    the hub tells it to stop. A restart (new process) registers again and carries on with a
    different random stream (nsf.job.common.worker_seed of its restarts)."""

    def __init__(self, worker_id: str, scene: str, scene_root: str, job: dict, index: int) -> None:
        ctx = ray.get_runtime_context()
        self.worker_id, self.scene, self.root = worker_id, scene, scene_root
        self.config = from_dict(JobConfig, job)
        self.hub = ray.get_actor(HUB_NAME, namespace=self.config.runtime.namespace)
        self.info = {"pid": os.getpid(), "node": ctx.get_node_id(), "ip": ray.util.get_node_ip_address(), "index": index}
        self.restarts = ray.get(self.hub.register_worker.remote(worker_id, scene, self.info))
        threading.Thread(target=self._loop, name="nsf-worker", daemon=True).start()

    def _heartbeat(self, hub, stats: dict) -> bool:
        """Send the counters -> whether to keep running; registers again with a hub restarted
        since (it waits for this worker to rejoin)."""
        keep = hub.heartbeat(self.worker_id, stats)
        if keep is None:
            hub.register_worker(self.worker_id, self.scene, self.info)
            keep = hub.heartbeat(self.worker_id, stats)
        return bool(keep)

    def _loop(self) -> None:
        from factory.worker import SceneWorker
        hub = HubProxy(self.hub)
        try:
            w = self.config.workers
            apply_threads(actor_threads(w.num_cpus))   # this thread renders: the CPUs the actor reserved
            worker = SceneWorker(self.root, w.triplets, device=resolve_device(w.device),
                                 seed=worker_seed(w.seed, self.worker_id, self.restarts), renderer=w.renderer)
            b = self.config.buffer
            writer = Writer(Store.open(b.url, storage_options=b.storage_options or None), hub)
            keep = self._heartbeat(hub, worker.stats())
            while keep:
                record = worker.next_triplet()
                try:
                    while keep and writer.write(record, timeout=w.write_timeout) is None:
                        keep = self._heartbeat(hub, worker.stats())
                except RecordRejected as e:  # counted by the hub per scene and reason; the next one
                    print(f"nsf worker {self.worker_id}: {e}", file=sys.stderr, flush=True)
                keep = keep and self._heartbeat(hub, worker.stats())
            hub.worker_exited(self.worker_id)
        except Exception as e:  # noqa: BLE001 - reported to the hub, shown by nsf stats
            try:
                hub.worker_failed(self.worker_id, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            except Exception:  # noqa: BLE001 - the hub is gone: the job is over
                pass

    def pid(self) -> int:
        return os.getpid()


class LearnerActor:
    """The Learner on its own process (and GPU), reading the buffer through the hub."""

    def __init__(self, job: dict, run_dir: str, resume: bool) -> None:
        self.job, self.run_dir, self.resume = job, run_dir, resume
        self.learner = self.reader = self.source = None
        self.meter = LearnerMeter()

    def open(self) -> dict:
        from learner.train import BufferSource, Learner
        config = from_dict(JobConfig, self.job)
        apply_threads(actor_threads(config.runtime.learner_num_cpus))
        hub = HubProxy(ray.get_actor(HUB_NAME, namespace=config.runtime.namespace))
        b = config.buffer
        store = Store.open(b.url, storage_options=b.storage_options or None)
        self.reader = Reader(store, hub, config.learner.batch_size, prefetch=2)
        self.source = CheckedSource(BufferSource(self.reader, hub), config.runtime.verify_batches)
        self.learner = Learner(config.learner, self.source, self.run_dir, resume=self.resume,
                               budget_seconds=config.runtime.max_seconds)
        return self.figures("training")

    def figures(self, state: str) -> dict:
        return self.meter.figures(self.learner, latest_checkpoint(self.learner), self.source, state)

    def train(self, seconds: float) -> dict:
        """Steps for about `seconds` (at least one, none past the configured steps) -> figures."""
        end = time.monotonic() + seconds
        while self.learner.steps_done < self.learner.config.steps:
            self.meter.add(self.learner.step())
            if time.monotonic() >= end:
                break
        return self.figures("training")

    def checkpoint(self) -> str:
        return str(self.learner.ensure_checkpoint())

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()
        if self.learner is not None:
            self.learner.close()


# -- job control -------------------------------------------------------------------------------

def worker_demand(config: JobConfig, resources: dict | None = None) -> dict:
    """Ray resources one worker actor asks for: {name: amount} ("CPU", "GPU", custom ones)."""
    w = config.workers
    demand = {"CPU": w.num_cpus, "GPU": w.num_gpus, **(resources if resources is not None else w.resources)}
    return {name: float(amount) for name, amount in demand.items() if amount}


def start_worker(hub, config: JobConfig, job: dict, scene: str, root: Path, index: int,
                 resources: dict | None = None) -> str:
    """Create worker actor `scene#index` (detached, restarted by Ray) in the job's namespace,
    registered with the hub as pending until it starts -> its worker id."""
    w = config.workers
    worker_id = f"{scene}#{index}"
    get(hub.expect_worker.remote(worker_id, scene, worker_demand(config, resources)))
    ray.remote(WorkerActor).options(
        name=worker_name(worker_id), namespace=config.runtime.namespace, lifetime="detached",
        num_cpus=w.num_cpus, num_gpus=w.num_gpus,
        resources=dict(resources if resources is not None else w.resources), max_restarts=w.max_restarts,
        max_task_retries=3, max_concurrency=2,
    ).remote(worker_id, scene, str(root), job, index)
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


def _kill(name: str, namespace: str) -> None:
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
        _kill(worker_name(i), namespace)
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


def _take_over(namespace: str, resume: bool) -> None:
    """Deal with a coordinator left by an earlier driver of this namespace."""
    try:
        old = ray.get_actor(HUB_NAME, namespace=namespace)
    except ValueError:
        return
    if not resume:
        raise JobError(f"a job is already running in Ray namespace {namespace!r} (actor {HUB_NAME!r} exists): "
                       f"stop its `nsf run` (Ctrl-C), or pass --resume to take over its buffer and run")
    try:
        for worker_id in get(old.worker_table.remote(), timeout=30):
            _kill(worker_name(worker_id), namespace)
        get(old.close.remote(), timeout=30)
    except (RayActorError, ray.exceptions.GetTimeoutError):
        pass
    ray.kill(old)


class RayRuntime:
    """The driver's runtime on Ray (nsf.job.driver.Runtime): the hub actor `hub`, a worker actor
    per scene worker of `roots` ({name: root}) and a LearnerActor with `gpus` GPUs (`demand`: its
    Ray resources), replaced from the newest checkpoint when its process dies (at most
    runtime.learner_max_restarts times; the figures count them as "restarts")."""

    def __init__(self, config: JobConfig, roots: dict[str, Path], hub, folder: Path, resume: bool,
                 gpus: float, demand: dict) -> None:
        self.config, self.roots, self.hub, self.folder, self.resume = config, roots, hub, folder, resume
        self.gpus, self.demand = gpus, demand
        self.job = to_dict(config)
        self.learner = None
        self.restarts = 0

    def open(self) -> dict:
        for name, root in self.roots.items():
            for i in range(self.config.workers.per_scene):
                start_worker(self.hub, self.config, self.job, name, root, i)
        return self.train()

    def wait_for_data(self, stop) -> None:
        """Also stops the job (`stop`) once every scene worker has failed: no data will come."""
        ticker = Ticker(self.config.runtime.status_every)
        while not stop.is_set():
            stats = get(self.hub.job_stats.remote())
            if stats["ready"] >= self.config.buffer.min_fill:
                return
            table = stats["workers"]["per_worker"]
            if table and all(w["state"] == "failed" for w in table.values()):
                first = next(w["error"] for _, w in sorted(table.items()))
                stop.stop(f"every scene worker failed (first: {first}; see `nsf stats`)")
                return
            if ticker.due():
                print(f"nsf run: waiting for the buffer to hold min_fill samples | "
                      f"{status_line(self.job_stats())}", flush=True)
            time.sleep(0.5)

    def train(self) -> dict:
        """Figures after CHUNK_SECONDS of training; with no learner actor (the first call, the
        first after one died) those of a new one instead, opened from the newest checkpoint
        (when resuming or after a death)."""
        while True:
            try:
                if self.learner is None:
                    self.learner, figures = _start_learner(self.job, self.folder, self.resume or self.restarts > 0,
                                                           self.gpus, self.demand)
                else:
                    figures = get(self.learner.train.remote(CHUNK_SECONDS))
                return dict(figures, restarts=self.restarts)
            except RayActorError as e:
                if self.restarts == self.config.runtime.learner_max_restarts:
                    raise
                self.restarts += 1
                print(f"nsf run: the learner actor died ({str(e).splitlines()[0][:120]}); starting a new one "
                      f"from the newest checkpoint (restart {self.restarts})", flush=True)
                if self.learner is not None:
                    ray.kill(self.learner)
                self.learner = None

    def checkpoint(self) -> str:
        return get(self.learner.checkpoint.remote())

    def report(self, figures: dict, wait: bool = False) -> None:
        ref = self.hub.report_learner.remote(figures)
        if wait:
            get(ref)

    def job_stats(self) -> dict:
        return job_stats(self.hub, self.config.runtime.namespace)

    def close(self) -> dict:
        return _shutdown(self.hub, self.learner, self.config.runtime.namespace)


def run_ray(config: JobConfig, workspace: str | Path, resume: bool = False) -> dict:
    """Run the job on Ray (connect to runtime.address, or start Ray here; nsf.job.driver.drive)
    until the learner reaches its steps, max_seconds of training pass or SIGINT/SIGTERM arrives;
    then checkpoint, stop the workers, write the buffer's last snapshot and remove the job's
    actors -> summary (drive's; seconds count from after connecting to Ray and preparing the scenes).
    This driver holds the run folder's RunLock from once it is connected (a bad address fails
    fast and writes nothing) to the end, before any scene is made or fitted (the learner actor
    writes into the folder on the driver's behalf)."""
    rt = config.runtime
    check_job(config, workspace, resume)
    start = {"num_cpus": rt.num_cpus, "include_dashboard": rt.dashboard, "dashboard_host": rt.dashboard_host}
    connect(rt.address, rt.namespace, start=start, log_to_driver=True)
    with RunLock(run_dir(config, workspace), "nsf run"):
        return _run_ray(config, workspace, resume)


def _run_ray(config: JobConfig, workspace: str | Path, resume: bool) -> dict:
    rt = config.runtime
    roots = prepare_scenes(config, workspace)
    began = time.monotonic()
    _take_over(rt.namespace, resume)
    # restarted whenever its process dies: it rebuilds the index from the store, takes on the
    # leases in flight and the workers register again; a call cut off by its death is retried
    # on the restarted hub (3 times at most, so a hub that cannot start again fails the calls)
    hub = ray.remote(HubActor).options(name=HUB_NAME, namespace=rt.namespace, lifetime="detached",
                                       max_concurrency=64, num_cpus=0, max_restarts=-1,
                                       max_task_retries=3).remote(to_dict(config.buffer), to_dict(config),
                                                                  uuid.uuid4().hex)
    get(hub.ping.remote())
    gpus = rt.learner_num_gpus
    if gpus is None:
        gpus = 1.0 if ray.cluster_resources().get("GPU", 0) >= 1 else 0.0
    learner_demand = {name: amount for name, amount in (("CPU", rt.learner_num_cpus), ("GPU", gpus)) if amount}
    count = len(roots) * config.workers.per_scene
    one = worker_demand(config)
    demand = {name: count * one.get(name, 0.0) + learner_demand.get(name, 0.0) for name in {**one, **learner_demand}}
    short = shortfall(demand)
    if short:
        print(f"nsf run: warning: the job ({count} workers and the learner) {short}; what does not fit "
              f"waits for resources (`nsf stats` lists pending workers)", flush=True)
    runtime = RayRuntime(config, roots, hub, run_dir(config, workspace), resume, gpus, learner_demand)
    try:
        return drive(config, workspace, runtime, began)
    except RayActorError as e:
        raise JobError(f"the learner actor died ({str(e).splitlines()[0][:160]}); the buffer is intact: "
                       f"rerun with --resume to continue from the last checkpoint") from None


def _start_learner(job: dict, folder: Path, resume: bool, gpus: float, demand: dict) -> tuple:
    """A LearnerActor training into `folder` (resume: from its newest checkpoint), opened ->
    (actor, its first figures); says every status_every s while Ray has not started it."""
    rt = from_dict(JobConfig, job).runtime
    learner = ray.remote(LearnerActor).options(num_cpus=rt.learner_num_cpus, num_gpus=gpus,
                                               max_restarts=0).remote(job, str(folder), resume)
    opened = learner.open.remote()
    while not ray.wait([opened], timeout=rt.status_every)[0]:
        print(f"nsf run: the learner has not started yet: {shortfall(demand) or 'starting'}", flush=True)
    return learner, get(opened)


def _shutdown(hub, learner, namespace: str) -> dict:
    """Stop the workers, close the learner and the coordinator (last snapshot), remove the actors."""
    try:
        stop_workers(hub, namespace)
        if learner is not None:
            try:
                get(learner.close.remote())
            except RayActorError:
                pass
            ray.kill(learner)
        stats = get(hub.job_stats.remote())
        get(hub.close.remote())
    finally:
        ray.kill(hub)
    return stats


def attach_scene(entry: str, workspace: str | Path, address: str | None, namespace: str, workers: int = 1,
                 resources: dict | None = None, wait: float = 30.0) -> tuple[list[str], dict[str, str]]:
    """Add `workers` workers of scene `entry` to the running job (made/added/fitted first if
    needed, with the job's settings) and wait up to `wait` s until they started -> (their worker
    ids, {worker id: what it waits for} of those still pending: Ray starts them when it can)."""
    connect(address, namespace)
    hub = find_hub(namespace)
    job = get(hub.job_config.remote())
    config = from_dict(JobConfig, job)
    scene = parse_entry(entry)
    root = prepare_scene(scene, workspace, config)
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
