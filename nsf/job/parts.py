"""One builder of the job's parts: the scene worker, the store, the coordinator of a buffer no
one writes into, and the learner's data source (Reader -> BufferSource). The local runtime, the
Ray actors, `nsf train` and the benchmarks all build them here, so Store -> Coordinator ->
Reader -> source -> Learner is wired once.
"""
from __future__ import annotations

import zlib
from collections.abc import Callable
from pathlib import Path

from buffer import BufferConfig, Coordinator, Reader, Store
from common.device import resolve_device
from factory.triplets.config import TripletConfig
from factory.triplets.worker import SceneWorker
from nsf.job.source import BufferSource
from nsf.jobconfig import WorkersConfig


def worker_seed(seed: int, worker_id: str, restarts: int) -> int:
    """The seed of scene worker `worker_id` ("scene#index") started `restarts` times before, in a
    job of workers.seed `seed`: distinct per scene, index and restart, the same in every process
    (crc32 of the id, never Python's salted hash()); a non-negative int for numpy's default_rng."""
    return (seed % 2**32) << 64 | zlib.crc32(worker_id.encode()) << 32 | restarts % 2**32


def open_worker(root: str | Path, triplets: TripletConfig, workers: WorkersConfig, worker_id: str,
                restarts: int = 0) -> SceneWorker:
    """Scene worker `worker_id` ("scene#index") of the scene at `root`, rendering with `triplets`
    (its scene's: nsf.job.scenes.scene_group) and the job's worker settings (renderer, device;
    its seed from workers.seed, its id and `restarts`)."""
    return SceneWorker(root, triplets, device=resolve_device(workers.device),
                       seed=worker_seed(workers.seed, worker_id, restarts), renderer=workers.renderer)


def open_store(buffer: BufferConfig) -> Store:
    """The existing store of the job's buffer (a process other than the hub's: a Ray actor)."""
    return Store.open(buffer.url, storage_options=buffer.storage_options or None)


def fixed_coordinator(url: str, batch_size: int, seed: int) -> Coordinator:
    """A Coordinator over the existing store at `url` that no one writes into (`nsf train`, the
    benchmarks' fixed buffers): its layout taken from the store, ready once it holds a batch,
    no rate limit (samples_per_insert 0), sampling from `seed`."""
    store = Store.open(url)
    return Coordinator(BufferConfig(
        url=url, capacity=store.capacity, height=store.height, width=store.width, meta_bytes=store.meta_bytes,
        compression=store.compression, min_fill=min(batch_size, store.capacity), samples_per_insert=0.0,
        seed=seed), store=store)


def open_learner_source(store: Store, coordinator, batch_size: int, prefetch: int,
                        starved: Callable[[], object] | None = None) -> BufferSource:
    """The learner's source on the buffer: a Reader of `store` sampling from `coordinator` (a
    Coordinator or a proxy with its methods), `prefetch` batches read ahead (0: read in
    next_batch), `starved` as BufferSource's. Close it (BufferSource.close) to stop the reader."""
    return BufferSource(Reader(store, coordinator, batch_size, prefetch=prefetch), starved)
