"""Local mode: the whole job in one process, no Ray — the job driver (nsf.job.driver) over a
cooperative loop of "render k triplets, train one step" with the same parts the Ray actors
wrap (nsf.job.parts: SceneWorker, Writer and the learner's source on the JobHub's coordinator,
Learner). When the learner's batch cannot be sampled yet (buffer below min_fill, or the rate
limiter waits for inserts) the source renders more triplets until it can (BufferSource's
`starved`), so that time counts as the learner's data wait.
"""
from __future__ import annotations

import itertools
import os
import sys
import time
from pathlib import Path

from buffer import RecordRejected, Writer
from factory.errors import FactoryError
from factory.triplets.worker import SceneWorker
from learner.train import Learner
from nsf.config import to_dict
from nsf.job.driver import drive, run_location
from nsf.job.run_folder import RunFolder
from nsf.job.hub import JobHub
from nsf.job.learning import LearnerMeter, latest_checkpoint
from nsf.job.parts import open_learner_source, open_worker
from nsf.job.preflight import check_job
from nsf.job.run_lock import RunLock
from nsf.job.scenes import prepare_scenes, scene_group
from nsf.jobconfig import JobConfig


class Producer:
    """Round-robin over in-process SceneWorkers, writing into the buffer. A rendered triplet
    that cannot be leased right now (rate limiter) is kept and written first next time; one
    the writer rejects (bad values: counted per scene and reason) is dropped with one line.
    A worker that gives up (FactoryError: its renders keep failing the quality gate) is marked
    failed at the hub, as a Ray worker is, and left out with one line: its triplets already in
    the buffer stay and the other scenes go on; when every worker has failed, its error ends
    the job."""

    def __init__(self, hub: JobHub, workers: dict[str, SceneWorker]) -> None:
        self.hub = hub
        self.writer = Writer(hub.coordinator.store, hub.coordinator)
        self.workers = dict(workers)
        self.order = itertools.cycle(list(workers))
        self.pending: dict | None = None

    def _next_triplet(self) -> dict:
        """The next rendered triplet of the round-robin, leaving out workers that give up."""
        while True:
            worker_id = next(self.order)
            if worker_id not in self.workers:
                continue
            worker = self.workers[worker_id]
            try:
                record = worker.next_triplet()
            except FactoryError as e:
                self.hub.worker_failed(worker_id, str(e))
                del self.workers[worker_id]
                if not self.workers:
                    raise
                print(f"nsf run: worker {worker_id} stopped ({e}); the job goes on with "
                      f"{len(self.workers)} worker(s)", file=sys.stderr, flush=True)
                continue
            self.hub.heartbeat(worker_id, worker.stats())
            return record

    def produce(self, n: int = 1) -> int:
        """Render and write up to n triplets -> how many were written (fewer when inserts block)."""
        written = 0
        for _ in range(n):
            if self.pending is None:
                self.pending = self._next_triplet()
            try:
                if self.writer.write(self.pending, timeout=0) is None:
                    return written
                written += 1
            except RecordRejected as e:
                print(f"nsf run: {e}", file=sys.stderr, flush=True)
            self.pending = None
        return written


class LocalRuntime:
    """The driver's runtime in one process (nsf.job.driver.Runtime): SceneWorkers of the scenes
    `roots` ({name: root}) and the Learner in this process, the hub a plain JobHub."""

    def __init__(self, config: JobConfig, roots: dict[str, Path], hub: JobHub, location: str, resume: bool) -> None:
        self.config, self.roots, self.hub, self.resume = config, roots, hub, resume
        self.run = RunFolder(location, config.buffer.storage_options or None)
        self.workers: dict[str, SceneWorker] = {}
        self.learner = self.producer = self.source = None
        self.meter = LearnerMeter()

    def open(self) -> dict:
        w = self.config.workers
        for name, root in self.roots.items():
            for i in range(w.per_scene):
                worker_id = f"{name}#{i}"
                self.workers[worker_id] = open_worker(root, scene_group(self.config, name).triplets, w, worker_id)
                self.hub.register_worker(worker_id, name, {"pid": os.getpid(), "node": "local", "index": i})
        self.producer = Producer(self.hub, self.workers)
        coordinator = self.hub.coordinator
        self.source = open_learner_source(coordinator.store, coordinator, self.config.learner.batch_size,
                                          prefetch=0, starved=self.producer.produce)
        self.learner = Learner(self.config.learner, self.source, self.run.open(self.resume), resume=self.resume,
                               budget_seconds=self.config.runtime.max_seconds)
        return self._figures()

    def wait_for_data(self, stop) -> None:
        while not stop.is_set() and self.hub.coordinator.stats()["ready"] < self.config.buffer.min_fill:
            self.producer.produce(1)

    def train(self) -> dict:
        self.producer.produce(self.config.runtime.render_per_step)
        self.meter.add(self.learner.step())
        self.run.sync_new(self.learner.latest_checkpoint())
        return self._figures()

    def _figures(self) -> dict:
        return self.meter.figures(self.learner, self.run.shown(latest_checkpoint(self.learner)), self.source,
                                  "training")

    def checkpoint(self) -> str:
        path = str(self.learner.ensure_checkpoint())
        self.run.sync()
        return self.run.shown(path)

    def report(self, figures: dict, wait: bool = False) -> None:  # noqa: ARG002 - a plain call: always waits
        self.hub.report_learner(figures)
        for worker_id, worker in self.producer.workers.items():   # idle between renders here, not gone
            self.hub.heartbeat(worker_id, worker.stats())

    def job_stats(self) -> dict:
        return self.hub.job_stats()

    def close(self) -> dict:
        try:
            for worker_id in self.workers:      # a failed worker stays failed
                self.hub.worker_exited(worker_id)
            return self.hub.job_stats()
        finally:
            if self.source is not None:
                self.source.close()
            if self.learner is not None:
                self.learner.close()
                self.run.sync()
            self.hub.close()


def run_local(config: JobConfig, workspace: str | Path, resume: bool = False) -> dict:
    """Run the job in this process (nsf.job.driver.drive) until the learner reaches its steps,
    max_seconds of training pass or SIGINT/SIGTERM arrives; always ends with a checkpoint and a
    consistent buffer -> summary (drive's; seconds count from after scene preparation). Holds
    the run folder's RunLock throughout, from before the checks."""
    with RunLock(run_location(config, workspace), "nsf run", config.buffer.storage_options or None):
        return _run_local(config, workspace, resume)


def _run_local(config: JobConfig, workspace: str | Path, resume: bool) -> dict:
    check_job(config, workspace, resume)
    roots = prepare_scenes(config, workspace)
    began = time.monotonic()
    hub = JobHub(config.buffer, to_dict(config))
    return drive(config, workspace, LocalRuntime(config, roots, hub, run_location(config, workspace), resume), began)
