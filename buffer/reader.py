"""`Reader`: validated training batches from the buffer, prefetched on a background thread.

A batch is a loop of single-slot reads (Zarr's orthogonal indexing is slow). Each slot is
validated: its meta row must carry the sampled version and every array its checksum (XXH3-64), so a slot
overwritten or half-written meanwhile is dropped (reported to the coordinator) and another is
sampled in its place. Batches are contiguous torch tensors, pinned when CUDA is available, one
per field of the triplet record in its batch dtype and shape [B,H,W,...] (`common.record`:
left, center, right uint8 [B,H,W,3], disparity float32 [B,H,W] pixels, ao float32 [B,H,W]),
and "meta": the stored meta row of each item, with "slot" and "version".
"""
from __future__ import annotations

import queue
import threading
import time

import numpy as np
import torch

from buffer.errors import BufferError
from buffer.store import CHECKSUM_KEY, Store, checksum
from common.record import ARRAYS, CHECKSUM_ORDER

_SAMPLE_POLL = 0.5   # seconds a sample() call waits before the thread checks for close()
_MAX_BAD_ROUNDS = 50  # consecutive sample rounds without one valid slot before giving up


def read_valid(store: Store, slot: int, version: int) -> tuple[dict[str, np.ndarray], dict] | None:
    """The arrays and meta record of (slot, version), or None if the slot no longer holds
    exactly that sample: wrong version in its meta row (overwritten, being written), an array
    not matching its checksum (torn), or a chunk or row that fails to decode."""
    try:
        arrays, meta = store.read_slot(slot)
    except Exception:  # noqa: BLE001 - a chunk replaced mid-read may fail to decode
        return None
    if meta is None or meta.get("version") != version:
        return None
    hashes = meta.get(CHECKSUM_KEY) or {}
    if any(hashes.get(name) != checksum(arrays[name]) for name in CHECKSUM_ORDER):
        return None
    return arrays, meta


class Reader:
    """`coordinator` is a `Coordinator` or a proxy with the same methods. prefetch = number of
    batches read ahead on a background thread (0 reads in `next_batch`). device: where
    `next_batch` puts the tensors (None keeps them on the CPU).

    `counts`: batches assembled; slot reads; reads dropped (failed validation: overwritten
    meanwhile or damaged); samples verified (in the assembled batches: each sample's checksums
    matched when read, the one check of its bytes); torn (dropped reads of a pair the
    coordinator still held current: bytes not those their writer committed, not an overwrite)."""

    def __init__(self, store: Store, coordinator, batch_size: int, prefetch: int = 2,
                 device: str | torch.device | None = None) -> None:
        if batch_size <= 0:
            raise BufferError(f"batch_size must be positive, got {batch_size}")
        self.store = store
        self.coordinator = coordinator
        self.batch_size = batch_size
        self.device = torch.device(device) if device is not None else None
        self.pin = torch.cuda.is_available()
        self.counts = {"batches": 0, "reads": 0, "dropped": 0, "verified": 0, "torn": 0}
        self._stop = threading.Event()
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._thread = None
        if prefetch > 0:
            self._thread = threading.Thread(target=self._prefetch, name="buffer-reader", daemon=True)
            self._thread.start()

    def _empty(self) -> dict:
        b, h, w = self.batch_size, self.store.height, self.store.width

        batch = {spec.name: torch.empty(spec.batch_shape(b, h, w), dtype=getattr(torch, spec.batch_dtype),
                                        pin_memory=self.pin) for spec in ARRAYS}
        batch["meta"] = []
        return batch

    def _assemble(self, deadline: float | None) -> dict | None:
        """One validated batch, or None when `deadline` passes or the reader is closed."""
        batch = self._empty()
        filled, bad_rounds = 0, 0
        while filled < self.batch_size:
            if self._stop.is_set() or (deadline is not None and time.time() >= deadline):
                return None
            wait = _SAMPLE_POLL if deadline is None else max(0.0, min(_SAMPLE_POLL, deadline - time.time()))
            pairs = self.coordinator.sample(self.batch_size - filled, timeout=wait)
            failed = []
            for slot, version in pairs:
                got = read_valid(self.store, slot, version)
                self.counts["reads"] += 1
                if got is None:
                    failed.append([slot, version])
                    continue
                arrays, meta = got
                for name in arrays:  # to each field's batch dtype (ao: float16 -> float32)
                    np.copyto(batch[name][filled].numpy(), arrays[name])
                batch["meta"].append(meta)
                filled += 1
            if failed:
                self.counts["dropped"] += len(failed)
                # still current (asked before the report frees it): damaged, not overwritten meanwhile
                self.counts["torn"] += sum(bool(self.coordinator.is_current(slot, version)) for slot, version in failed)
                self.coordinator.report_reads(failed)
                bad_rounds = bad_rounds + 1 if len(failed) == len(pairs) else 0
                if bad_rounds >= _MAX_BAD_ROUNDS:
                    raise BufferError(f"{self.store.url}: {bad_rounds} sample rounds in a row found only "
                                      f"invalid slots; the store may be damaged (run `nsf buffer check`)")
        self.counts["batches"] += 1
        self.counts["verified"] += self.batch_size
        return batch

    def _prefetch(self) -> None:
        try:
            while not self._stop.is_set():
                batch = self._assemble(None)
                while batch is not None and not self._stop.is_set():
                    try:
                        self._queue.put(batch, timeout=_SAMPLE_POLL)
                        break
                    except queue.Full:
                        continue
        except BaseException as e:  # handed to the consumer by next_batch
            self._queue.put(e)

    def next_batch(self, timeout: float | None = None) -> dict:
        """The next validated batch; TimeoutError after `timeout` seconds without one."""
        if self._thread is None:
            batch = self._assemble(None if timeout is None else time.time() + timeout)
        else:
            try:
                batch = self._queue.get(timeout=timeout)
            except queue.Empty:
                batch = None
            if isinstance(batch, BaseException):
                raise batch
        if batch is None:
            raise TimeoutError(f"{self.store.url}: no batch of {self.batch_size} within {timeout} s "
                               f"(buffer below min_fill, or the rate limiter waits for inserts)")
        if self.device is not None and self.device.type != "cpu":
            batch = {k: (v.to(self.device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}
        return batch

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
