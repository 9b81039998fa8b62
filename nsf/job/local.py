"""Local mode: the whole job in one process, no Ray — a cooperative loop of "render k triplets,
train one step" over the same objects the Ray actors wrap (SceneWorker, Writer, JobHub as the
coordinator, Reader, Learner). When the learner's batch cannot be sampled yet (buffer below
min_fill, or the rate limiter waits for inserts) the source renders more triplets until it can,
so that time counts as the learner's data wait.
"""
from __future__ import annotations

import itertools
import os
import sys
import time
from pathlib import Path

from buffer import Reader, RecordRejected, Writer
from factory.worker import SceneWorker
from learner.train import BufferSource, Learner
from nsf.config import to_dict
from nsf.job.common import Ticker, run_dir, status_line, stop_on_signals
from nsf.job.hub import JobHub
from nsf.job.learning import CheckedSource, LearnerMeter, latest_checkpoint
from nsf.job.scenes import prepare_scenes
from nsf.job.validate import check_job
from nsf.jobconfig import JobConfig

_POLL = 0.05   # seconds one sample attempt waits before the source renders another triplet


def renderer_device(device: str, has_gpu: bool) -> str:
    return ("cuda" if has_gpu else "cpu") if device == "auto" else device


class Producer:
    """Round-robin over in-process SceneWorkers, writing into the buffer. A rendered triplet
    that cannot be leased right now (rate limiter) is kept and written first next time; one
    the writer rejects (bad values: counted per scene and reason) is dropped with one line."""

    def __init__(self, hub: JobHub, workers: dict[str, SceneWorker]) -> None:
        self.hub = hub
        self.writer = Writer(hub.store, hub)
        self.workers = workers
        self.order = itertools.cycle(list(workers.items()))
        self.pending: dict | None = None

    def produce(self, n: int) -> int:
        """Render and write up to n triplets -> how many were written (fewer when inserts block)."""
        written = 0
        for _ in range(n):
            if self.pending is None:
                worker_id, worker = next(self.order)
                self.pending = worker.next_triplet()
                self.hub.heartbeat(worker_id, worker.stats())
            try:
                if self.writer.write(self.pending, timeout=0) is None:
                    return written
                written += 1
            except RecordRejected as e:
                print(f"nsf run: {e}", file=sys.stderr, flush=True)
            self.pending = None
        return written


class CooperativeSource:
    """Learner source: a batch from the Reader, rendering one more triplet whenever none can be
    sampled yet. TimeoutError after `timeout` seconds without a batch."""

    def __init__(self, reader: Reader, producer: Producer) -> None:
        self.reader = reader
        self.producer = producer
        self.counts = reader.counts

    def next_batch(self, timeout: float | None = None) -> dict:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self.reader.next_batch(timeout=_POLL)
            except TimeoutError:
                if deadline is not None and time.monotonic() > deadline:
                    raise
                self.producer.produce(1)


def run_local(config: JobConfig, workspace: str | Path, resume: bool = False) -> dict:
    """Run the job in this process until the learner reaches its steps, max_seconds passes or
    SIGINT/SIGTERM arrives; always ends with a checkpoint and a consistent buffer -> summary
    {steps, target_steps, checkpoint, buffer, ready, scenes, stopped, run_dir, learner (figures),
    workers, inserts, seconds (after scene preparation), first_step_seconds}."""
    import torch
    check_job(config, workspace, resume)
    roots = prepare_scenes(config, workspace)
    hub = JobHub(config.buffer, to_dict(config))
    device = renderer_device(config.workers.device, torch.cuda.is_available())
    workers: dict[str, SceneWorker] = {}
    for name, root in roots.items():
        for i in range(config.workers.per_scene):
            worker_id = f"{name}#{i}"
            workers[worker_id] = SceneWorker(root, config.workers.triplets, device=device,
                                             seed=config.workers.seed + 1000 * i + len(workers),
                                             renderer=config.workers.renderer)
            hub.register_worker(worker_id, name, {"pid": os.getpid(), "node": "local", "index": i})
    producer = Producer(hub, workers)
    reader = Reader(hub.store, hub, config.learner.batch_size, prefetch=0)
    source = CheckedSource(BufferSource(CooperativeSource(reader, producer), hub), config.runtime.verify_batches)
    stopped = False
    learner = None
    try:
        learner = Learner(config.learner, source, run_dir(config, workspace), resume=resume)
        meter = LearnerMeter()
        ticker = Ticker(config.runtime.status_every)
        start = time.monotonic()
        first_step = None
        with stop_on_signals() as stop:
            while learner.steps_done < config.learner.steps:
                # The time budget counts training only: from the first step (the buffer filled to min_fill).
                trained = time.monotonic() - start - (first_step or 0.0)
                if stop.is_set() or (config.runtime.max_seconds and first_step and trained > config.runtime.max_seconds):
                    stopped = True
                    break
                producer.produce(config.runtime.render_per_step)
                meter.add(learner.step())
                first_step = first_step or time.monotonic() - start
                hub.report_learner(meter.figures(learner, latest_checkpoint(learner), source, "training"))
                if ticker.due():
                    print(f"nsf run: {status_line(hub.job_stats())}", flush=True)
        checkpoint = latest_checkpoint(learner)
        if checkpoint is None or not checkpoint.endswith(f"step_{learner.steps_done:07d}.pt"):
            checkpoint = str(learner.save_checkpoint())
        hub.report_learner(meter.figures(learner, checkpoint, source, "stopped" if stopped else "finished"))
        for worker_id in workers:
            hub.worker_exited(worker_id)
        stats = hub.job_stats()
    finally:
        reader.close()
        if learner is not None:
            learner.close()
        hub.close()
    return {"steps": learner.steps_done, "target_steps": config.learner.steps, "checkpoint": checkpoint,
            "buffer": hub.store.url, "ready": stats["ready"], "scenes": sorted(stats["scenes"]),
            "stopped": stopped, "run_dir": str(learner.run_dir), "learner": stats["learner"],
            "workers": stats["workers"], "inserts": stats["inserts"], "seconds": time.monotonic() - start,
            "first_step_seconds": first_step}
