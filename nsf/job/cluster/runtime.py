"""The job on Ray: `run_ray` runs nsf.job.driver.drive over a `RayRuntime` (the hub actor,
a worker actor per scene worker, a LearnerActor replaced from the newest checkpoint when its
process dies: runtime.learner_max_restarts), and `_shutdown` removes the job's actors at its end.
"""
from __future__ import annotations

import time
import uuid
from pathlib import Path

import ray
from ray.exceptions import RayActorError

from nsf.config import to_dict
from nsf.errors import JobError
from nsf.job.cluster.actors import HUB_NAME, HubActor, LearnerActor, code_env, get, worker_name
from nsf.job.cluster.workers import job_stats, kill_actor, shortfall, start_worker, stop_workers, worker_demand
from nsf.job.connection import connect
from nsf.job.driver import drive, run_location
from nsf.job.preflight import check_job
from nsf.job.progress import Ticker, status_line
from nsf.job.run_lock import RunLock
from nsf.job.node_check import versions
from nsf.job.scenes import prepare_scenes
from nsf.job.shared_scenes import scene_locations
from nsf.jobconfig import JobConfig

CHUNK_SECONDS = 1.0       # learner training time per driver round trip


def _take_over(namespace: str, resume: bool) -> None:
    """Deal with a hub actor left by an earlier driver of this namespace."""
    try:
        old = ray.get_actor(HUB_NAME, namespace=namespace)
    except ValueError:
        return
    if not resume:
        raise JobError(f"a job is already running in Ray namespace {namespace!r} (actor {HUB_NAME!r} exists): "
                       f"stop its `nsf run` (Ctrl-C), or pass --resume to take over its buffer and run")
    try:
        for worker_id in get(old.worker_table.remote(), timeout=30):
            kill_actor(worker_name(worker_id), namespace)
        get(old.close.remote(), timeout=30)
    except (RayActorError, ray.exceptions.GetTimeoutError):
        pass
    ray.kill(old)


class RayRuntime:
    """The driver's runtime on Ray (nsf.job.driver.Runtime): the hub actor `hub`, a worker actor
    per scene worker of `roots` ({name: root}) and a LearnerActor with `gpus` GPUs (`demand`: its
    Ray resources), replaced from the newest checkpoint when its process dies (at most
    runtime.learner_max_restarts times; the figures count them as "restarts")."""

    def __init__(self, config: JobConfig, roots: dict[str, str], hub, location: str, resume: bool,
                 gpus: float, demand: dict) -> None:
        self.config, self.roots, self.hub, self.location, self.resume = config, roots, hub, location, resume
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
                    self.learner, figures = _start_learner(self.config, self.location, self.resume or self.restarts > 0,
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
    connect(rt.address, rt.namespace, start=start, log_to_driver=True, runtime_env=code_env(config))
    with RunLock(run_location(config, workspace), "nsf run", config.buffer.storage_options or None):
        return _run_ray(config, workspace, resume)


def _run_ray(config: JobConfig, workspace: str | Path, resume: bool) -> dict:
    rt = config.runtime
    roots = scene_locations(config, prepare_scenes(config, workspace))
    began = time.monotonic()
    _take_over(rt.namespace, resume)
    # restarted whenever its process dies: it rebuilds the index from the store, takes on the
    # leases in flight and the workers register again; a call cut off by its death is retried
    # on the restarted hub (3 times at most, so a hub that cannot start again fails the calls)
    hub = ray.remote(HubActor).options(name=HUB_NAME, namespace=rt.namespace, lifetime="detached",
                                       max_concurrency=64, num_cpus=0, max_restarts=-1, max_task_retries=3).remote(to_dict(config.buffer), to_dict(config),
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
    runtime = RayRuntime(config, roots, hub, run_location(config, workspace), resume, gpus, learner_demand)
    try:
        return drive(config, workspace, runtime, began)
    except RayActorError as e:
        raise JobError(f"the learner actor died ({str(e).splitlines()[0][:160]}); the buffer is intact: "
                       f"rerun with --resume to continue from the last checkpoint") from None


def _start_learner(config: JobConfig, location: str, resume: bool, gpus: float, demand: dict) -> tuple:
    """A LearnerActor training into the run at `location` (resume: from its newest checkpoint),
    opened -> (actor, its first figures); says every status_every s while Ray has not started it."""
    rt = config.runtime
    learner = ray.remote(LearnerActor).options(num_cpus=rt.learner_num_cpus, num_gpus=gpus,
                                               max_restarts=0).remote(to_dict(config), location, resume, versions())
    opened = learner.open.remote()
    while not ray.wait([opened], timeout=rt.status_every)[0]:
        print(f"nsf run: the learner has not started yet: {shortfall(demand) or 'starting'}", flush=True)
    return learner, get(opened)


def _shutdown(hub, learner, namespace: str) -> dict:
    """Stop the workers, close the learner and the hub (the buffer's last snapshot), remove the actors."""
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
