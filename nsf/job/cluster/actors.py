"""The job's Ray actors and how they are reached.

- ``hub``: a named, detached `HubActor` (a JobHub: the job registry, answering the buffer
  Coordinator's methods by forwarding them to its coordinator) in the job's namespace (default
  ``nsf``); `nsf attach`, `nsf detach` and `nsf stats --address` find it with ``ray.get_actor``
  (`find_hub`). It exports the job's Ray metrics. Ray restarts it whenever its process dies: it
  rebuilds the index from the store, takes on the leases of writes in flight
  (Coordinator.commit), issues versions of a new generation (never a (slot, version) the hub
  before it leased), takes on the worker registry and learner figures kept in the buffer's
  snapshot (JobHub), and the workers rejoin with their next heartbeat.
- ``worker:<scene>#<i>``: a named, detached `WorkerActor` per scene worker, restarted by Ray
  (max_restarts) when its process dies; its constructor starts the render loop on a thread, so
  a restarted worker resumes producing by itself. It writes samples straight into the Zarr
  store with buffer.Writer; only slot ids, versions and summaries go through Ray.
- the `LearnerActor` (a GPU when the cluster has one) reads batches with buffer.Reader and
  trains in chunks the driver asks for, so the driver can stop it between chunks.
Every argument crossing Ray is a plain value (configs as dicts), never a pickled object of ours.
"""
from __future__ import annotations

import os
import sys
import threading
import time

import ray
from ray.exceptions import RayTaskError

from buffer import BufferConfig, RecordRejected, Writer
from common.errors import UserError
from common.remote import is_url
from nsf.config import from_dict
from nsf.errors import JobError
from nsf.job.hub import JobHub
from nsf.job.learning import LearnerMeter, latest_checkpoint
from nsf.job.node_check import check_node
from nsf.job.run_folder import RunFolder
from nsf.job.shared_scenes import fetch_scene
from nsf.jobconfig import JobConfig
from nsf.threads import actor_threads, apply_threads

HUB_NAME = "hub"          # the hub actor's name in the job's namespace
METRICS_SECONDS = 2.0     # period of the hub's metrics export


def worker_name(worker_id: str) -> str:
    return f"worker:{worker_id}"


def code_env(config: JobConfig) -> dict:
    """The runtime_env of the job's actors (given to ray.init: nsf.job.connection.connect): with
    runtime.ship_code, this checkout's packages as py_modules (Ray uploads each version once and
    unpacks it on every node that runs one), so a node needs only Python, Ray and our
    dependencies; else none (the nodes have our code)."""
    if not config.runtime.ship_code:
        return {}
    import buffer
    import common
    import configs
    import factory
    import learner
    import nsf
    return {"py_modules": [os.path.dirname(m.__file__) for m in (common, buffer, factory, learner, nsf, configs)]}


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
    """The running job's hub actor, or JobError."""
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
    passed to the job's Coordinator (`self.coordinator`), and exports Ray metrics every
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
        return self.coordinator.lease(scene, timeout=timeout)

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        return self.coordinator.commit(slot, version, summary)

    def abort(self, slot: int, version: int) -> bool:
        return self.coordinator.abort(slot, version)

    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        return self.coordinator.sample(batch_size, timeout=timeout)

    def report_reads(self, failed: list[list[int]]) -> None:
        return self.coordinator.report_reads(failed)

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        return self.coordinator.report_rejected(scene, count, reason)

    def is_current(self, slot: int, version: int) -> bool:
        return self.coordinator.is_current(slot, version)

    def stats(self) -> dict:
        return self.coordinator.stats()

    def index_table(self) -> list[list]:
        return self.coordinator.index_table()


class WorkerActor:
    """One scene worker: renders triplets of its scene and writes them into the buffer until
    the hub tells it to stop. A restart (new process) registers again and carries on with a
    different random stream (nsf.job.parts.worker_seed of its restarts)."""

    def __init__(self, worker_id: str, scene: str, scene_root: str, job: dict, index: int, versions: dict) -> None:
        ctx = ray.get_runtime_context()
        self.worker_id, self.scene, self.root, self.versions = worker_id, scene, scene_root, versions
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
        from nsf.job.parts import open_store, open_worker
        from nsf.job.scenes import scene_group
        hub = HubProxy(self.hub)
        try:
            w = self.config.workers
            check_node(self.versions, self.info["ip"])
            apply_threads(actor_threads(w.num_cpus))   # this thread renders: the CPUs the actor reserved
            root = self.root
            if is_url(root):                           # a scene stored for workers without the workspace
                began = time.monotonic()
                root, got = fetch_scene(root, self.config.buffer.storage_options or None, w.renderer)
                print(f"nsf worker {self.worker_id}: scene {self.scene!r} fetched from {self.root} "
                      f"({got} bytes, {time.monotonic() - began:.1f} s) into {root}", file=sys.stderr, flush=True)
            triplets = scene_group(self.config, self.scene).triplets
            worker = open_worker(root, triplets, w, self.worker_id, self.restarts)
            writer = Writer(open_store(self.config.buffer), hub)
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

    def __init__(self, job: dict, location: str, resume: bool, versions: dict) -> None:
        self.job, self.location, self.resume, self.versions = job, location, resume, versions
        self.learner = self.source = self.run = None
        self.meter = LearnerMeter()

    def open(self) -> dict:
        from learner.train import Learner
        from nsf.job.parts import open_learner_source, open_store
        config = from_dict(JobConfig, self.job)
        check_node(self.versions, ray.util.get_node_ip_address())
        apply_threads(actor_threads(config.runtime.learner_num_cpus))
        self.run = RunFolder(self.location, config.buffer.storage_options or None)
        hub = HubProxy(ray.get_actor(HUB_NAME, namespace=config.runtime.namespace))
        self.source = open_learner_source(open_store(config.buffer), hub, config.learner.batch_size, prefetch=2)
        self.learner = Learner(config.learner, self.source, self.run.open(self.resume), resume=self.resume,
                               budget_seconds=config.runtime.max_seconds)
        return self.figures("training")

    def figures(self, state: str) -> dict:
        return self.meter.figures(self.learner, self.run.shown(latest_checkpoint(self.learner)), self.source, state)

    def train(self, seconds: float) -> dict:
        """Steps for about `seconds` (at least one, none past the configured steps) -> figures."""
        end = time.monotonic() + seconds
        while self.learner.steps_done < self.learner.config.steps:
            self.meter.add(self.learner.step())
            if time.monotonic() >= end:
                break
        self.run.sync_new(self.learner.latest_checkpoint())
        return self.figures("training")

    def checkpoint(self) -> str:
        path = str(self.learner.ensure_checkpoint())
        self.run.sync()
        return self.run.shown(path)

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
        if self.learner is not None:
            self.learner.close()
            self.run.sync()
