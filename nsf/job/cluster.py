"""Ray mode: the job's plain objects as Ray actors.

- ``coordinator``: a named, detached `HubActor` (the buffer Coordinator + the job registry) in
  the job's namespace (default ``nsf``); `nsf attach`, `nsf detach` and `nsf stats --address`
  find it with ``ray.get_actor``. It exports the job's Ray metrics.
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
from pathlib import Path

import ray
from ray.exceptions import RayActorError, RayTaskError

from buffer import BufferConfig, BufferError, Reader, RecordRejected, Store, Writer
from factory.errors import FactoryError
from learner.errors import LearnerError
from nsf.config import ConfigError, from_dict, to_dict
from nsf.errors import JobError
from nsf.job.common import Ticker, run_dir, status_line, stop_on_signals
from nsf.job.hub import JobHub
from nsf.job.learning import CheckedSource, LearnerMeter, latest_checkpoint
from nsf.job.scenes import parse_entry, prepare_scene, prepare_scenes
from nsf.job.validate import check_job
from nsf.jobconfig import JobConfig

HUB_NAME = "coordinator"
USER_ERRORS = (JobError, ConfigError, BufferError, FactoryError, LearnerError)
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
        if isinstance(e.cause, USER_ERRORS):
            raise e.cause from None
        raise


# -- connecting --------------------------------------------------------------------------------

def connect(address: str | None, namespace: str, start: dict | None = None) -> None:
    """Join the Ray cluster at `address` (None: $RAY_ADDRESS, else start one here with the
    `start` arguments of ray.init, else "auto" = the cluster started on this machine)."""
    if ray.is_initialized():
        return
    kwargs = {"namespace": namespace, "log_to_driver": True}
    if address is None and not os.environ.get("RAY_ADDRESS"):
        if start is None:
            address = "auto"
        else:
            kwargs.update(start)
    try:
        ray.init(address=address, **kwargs)
    except ray.exceptions.AuthenticationError:  # a ConnectionError too: test it first
        raise JobError(f"Ray token authentication failed at {address or os.environ.get('RAY_ADDRESS')}: use the "
                       f"cluster's token (`ray get-auth-token` on the head) in $RAY_AUTH_TOKEN, the file "
                       f"$RAY_AUTH_TOKEN_PATH names, or ~/.ray/auth_token") from None
    except ConnectionError as e:
        raise JobError(f"cannot reach a Ray cluster at {address or os.environ.get('RAY_ADDRESS')} "
                       f"({str(e).splitlines()[0]}); start one with `ray start --head` or pass --address") from None


def find_hub(namespace: str):
    """The running job's coordinator actor, or JobError."""
    try:
        return ray.get_actor(HUB_NAME, namespace=namespace)
    except ValueError:
        raise JobError(f"no running job in Ray namespace {namespace!r} (no actor {HUB_NAME!r}); "
                       f"start one with `nsf run CONFIG`") from None


class HubProxy:
    """The hub actor's methods as blocking calls (what buffer.Writer / Reader expect)."""

    def __init__(self, handle) -> None:
        self.handle = handle

    def __getattr__(self, method: str):
        remote = getattr(self.handle, method)
        return lambda *args, **kwargs: get(remote.remote(*args, **kwargs))


# -- actors ------------------------------------------------------------------------------------

class HubActor(JobHub):
    """JobHub that also exports Ray metrics every METRICS_SECONDS."""

    def __init__(self, buffer: dict, job: dict) -> None:
        super().__init__(from_dict(BufferConfig, buffer), job)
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


class WorkerActor:
    """One scene worker: renders triplets of its scene and writes them into the buffer until
    the hub tells it to stop. A restart (new process) registers again and carries on with a
    different random stream."""

    def __init__(self, worker_id: str, scene: str, scene_root: str, job: dict, index: int) -> None:
        ctx = ray.get_runtime_context()
        self.worker_id, self.scene, self.root, self.index = worker_id, scene, scene_root, index
        self.config = from_dict(JobConfig, job)
        self.hub = ray.get_actor(HUB_NAME, namespace=ctx.namespace)
        info = {"pid": os.getpid(), "node": ctx.get_node_id(), "ip": ray.util.get_node_ip_address(), "index": index}
        self.restarts = ray.get(self.hub.register_worker.remote(worker_id, scene, info))
        threading.Thread(target=self._loop, name="nsf-worker", daemon=True).start()

    def _loop(self) -> None:
        import torch

        from factory.worker import SceneWorker
        from nsf.job.local import renderer_device
        hub = HubProxy(self.hub)
        try:
            w = self.config.workers
            seed = w.seed * 1_000_003 + self.index * 1009 + self.restarts
            device = renderer_device(w.device, torch.cuda.is_available())
            worker = SceneWorker(self.root, w.triplets, device=device, seed=seed, renderer=w.renderer)
            b = self.config.buffer
            writer = Writer(Store.open(b.url, storage_options=b.storage_options or None), hub)
            keep = hub.heartbeat(self.worker_id, worker.stats())
            while keep:
                record = worker.next_triplet()
                try:
                    while keep and writer.write(record, timeout=w.write_timeout) is None:
                        keep = hub.heartbeat(self.worker_id, worker.stats())
                except RecordRejected as e:  # counted by the hub per scene and reason; the next one
                    print(f"nsf worker {self.worker_id}: {e}", file=sys.stderr, flush=True)
                keep = keep and hub.heartbeat(self.worker_id, worker.stats())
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
        hub = HubProxy(ray.get_actor(HUB_NAME, namespace=ray.get_runtime_context().namespace))
        b = config.buffer
        store = Store.open(b.url, storage_options=b.storage_options or None)
        self.reader = Reader(store, hub, config.learner.batch_size, prefetch=2)
        self.source = CheckedSource(BufferSource(self.reader, hub), config.runtime.verify_batches)
        self.learner = Learner(config.learner, self.source, self.run_dir, resume=self.resume)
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
        """The newest checkpoint, written now unless one for the current step exists."""
        current = latest_checkpoint(self.learner)
        if current is None or not current.endswith(f"step_{self.learner.steps_done:07d}.pt"):
            current = str(self.learner.save_checkpoint())
        return current

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()
        if self.learner is not None:
            self.learner.close()


# -- job control -------------------------------------------------------------------------------

def start_worker(config: JobConfig, job: dict, scene: str, root: Path, index: int,
                 resources: dict | None = None) -> str:
    """Create worker actor `scene#index` (detached, restarted by Ray) -> its worker id."""
    w = config.workers
    worker_id = f"{scene}#{index}"
    ray.remote(WorkerActor).options(
        name=worker_name(worker_id), lifetime="detached", num_cpus=w.num_cpus, num_gpus=w.num_gpus,
        resources=dict(resources if resources is not None else w.resources), max_restarts=w.max_restarts,
        max_task_retries=3, max_concurrency=2,
    ).remote(worker_id, scene, str(root), job, index)
    return worker_id


def _kill(name: str) -> None:
    try:
        ray.kill(ray.get_actor(name))
    except ValueError:
        pass


def stop_workers(hub, scene: str | None = None, timeout: float = STOP_SECONDS) -> list[str]:
    """Ask the workers (of `scene`) to stop, wait until they did (or `timeout`), kill their actors."""
    ids = get(hub.stop_workers.remote(scene))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        table = get(hub.worker_table.remote())
        if all(table.get(i, {}).get("state") in ("exited", "failed", None) or not table[i]["alive"] for i in ids):
            break
        time.sleep(0.2)
    for i in ids:
        _kill(worker_name(i))
    return ids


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
            _kill(worker_name(worker_id))
        get(old.close.remote(), timeout=30)
    except (RayActorError, ray.exceptions.GetTimeoutError):
        pass
    ray.kill(old)


def run_ray(config: JobConfig, workspace: str | Path, resume: bool = False) -> dict:
    """Run the job on Ray (connect to runtime.address, or start Ray here) until the learner
    reaches its steps, max_seconds passes or SIGINT/SIGTERM arrives; then checkpoint, stop the
    workers, write the buffer's last snapshot and remove the job's actors -> summary (as run_local;
    seconds count from after connecting to Ray)."""
    rt = config.runtime
    check_job(config, workspace, resume)
    roots = prepare_scenes(config, workspace)
    start = {"num_cpus": rt.num_cpus, "include_dashboard": rt.dashboard, "dashboard_host": rt.dashboard_host}
    connect(rt.address, rt.namespace, start=start)
    began = time.monotonic()
    job = to_dict(config)
    _take_over(rt.namespace, resume)
    hub = ray.remote(HubActor).options(name=HUB_NAME, lifetime="detached", max_concurrency=64, num_cpus=0,
                                       max_restarts=3, max_task_retries=3).remote(to_dict(config.buffer), job)
    get(hub.ping.remote())
    gpus = rt.learner_num_gpus
    if gpus is None:
        gpus = 1.0 if ray.cluster_resources().get("GPU", 0) >= 1 else 0.0
    learner = None
    stopped = False
    try:
        for name, root in roots.items():
            for i in range(config.workers.per_scene):
                start_worker(config, job, name, root, i)
        learner = ray.remote(LearnerActor).options(num_cpus=rt.learner_num_cpus, num_gpus=gpus,
                                                   max_restarts=0).remote(job, str(run_dir(config, workspace)), resume)
        figures = get(learner.open.remote())
        ticker = Ticker(rt.status_every)
        first_step = None
        with stop_on_signals() as stop:
            while figures["steps"] < config.learner.steps:
                # As in local mode, the time budget counts training only (from the first step).
                trained = time.monotonic() - began - (first_step or 0.0)
                if stop.is_set() or (rt.max_seconds and first_step and trained > rt.max_seconds):
                    stopped = True
                    break
                figures = get(learner.train.remote(CHUNK_SECONDS))
                if figures["steps"] > 0:
                    first_step = first_step or time.monotonic() - began
                hub.report_learner.remote(figures)
                if ticker.due():
                    print(f"nsf run: {status_line(get(hub.job_stats.remote()))}", flush=True)
            figures["checkpoint"] = get(learner.checkpoint.remote())
            figures["state"] = "stopped" if stopped else "finished"
            get(hub.report_learner.remote(figures))
    except RayActorError as e:
        raise JobError(f"the learner actor died ({str(e).splitlines()[0][:160]}); the buffer is intact: "
                       f"rerun with --resume to continue from the last checkpoint") from None
    finally:
        stats = _shutdown(hub, learner)
    return {"steps": figures["steps"], "target_steps": config.learner.steps, "checkpoint": figures["checkpoint"],
            "buffer": config.buffer.url, "ready": stats["ready"], "scenes": sorted(stats["scenes"]),
            "stopped": stopped, "run_dir": str(run_dir(config, workspace)), "learner": stats["learner"],
            "workers": stats["workers"], "inserts": stats["inserts"], "seconds": time.monotonic() - began,
            "first_step_seconds": first_step}


def _shutdown(hub, learner) -> dict:
    """Stop the workers, close the learner and the coordinator (last snapshot), remove the actors."""
    try:
        stop_workers(hub)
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
                 resources: dict | None = None) -> list[str]:
    """Add `workers` workers of scene `entry` to the running job (made/added/fitted first if
    needed, with the job's settings) -> their worker ids."""
    connect(address, namespace)
    hub = find_hub(namespace)
    job = get(hub.job_config.remote())
    config = from_dict(JobConfig, job)
    scene = parse_entry(entry)
    root = prepare_scene(scene, workspace, config)
    table = get(hub.worker_table.remote())
    # fresh indices: reusing a detached worker's id would count as its restart
    first = 1 + max((int(i.rsplit("#", 1)[1]) for i, w in table.items() if w["scene"] == scene.name), default=-1)
    return [start_worker(config, job, scene.name, root, i, resources) for i in range(first, first + workers)]


def detach_scene(name: str, address: str | None, namespace: str, timeout: float = STOP_SECONDS) -> list[str]:
    """Stop every worker of scene `name` after its current triplet -> their worker ids. Its
    samples stay in the buffer until eviction replaces them."""
    connect(address, namespace)
    hub = find_hub(namespace)
    table = get(hub.worker_table.remote())
    if not any(w["scene"] == name for w in table.values()):
        scenes = sorted({w["scene"] for w in table.values()})
        raise JobError(f"scene {name!r} has no workers in the running job (scenes: {', '.join(scenes) or 'none'})")
    return stop_workers(hub, name, timeout)


def live_stats(address: str | None, namespace: str) -> dict:
    """JobHub.job_stats() of the running job."""
    connect(address, namespace)
    return get(find_hub(namespace).job_stats.remote())
