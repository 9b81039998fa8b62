"""The store self-test behind `nsf buffer check`: K writer processes and a reader hammer a
temporary buffer at a location; every served sample is checked against what was written.

Each record's arrays are generated from a random token kept in its meta row (random values in
each field's range, `common.record.ARRAYS`), and the first element of every array holds
``token % 251`` (a field whose range ends below 251, AO's [0, 1], that over 256). A served
sample whose arrays carry different tags mixes versions; one whose arrays differ from what
its meta token regenerates is torn.
At the end every slot the coordinator lists as ready must read back valid and be listed by an
index rebuilt from the store (else lost_committed). The rebuilt index may list more: samples
whose writer was killed after its meta row but before its commit are complete and valid.
Halfway through, one writer process is killed with SIGKILL and restarted (its lease expires).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from typing import Callable

import fsspec
import numpy as np
from fsspec.implementations.local import LocalFileSystem

from buffer.config import BufferConfig
from buffer.coordinator import Coordinator
from buffer.errors import BufferError
from buffer.reader import Reader, read_valid
from buffer.service import CoordinatorClient, CoordinatorServer
from buffer.rebuild import rebuild
from buffer.store import Store
from buffer.writer import Writer
from common.record import ARRAYS, ArrayField

_TAG = 251
_SMALL_TAG_SCALE = 256.0  # k / 256 is exact in float16 for k < 2048
_SPAN = 64.0  # values of an unbounded field are drawn in [low, low + 64)


def _tag_scale(spec: ArrayField) -> float:
    """What a field's tag is divided by: 256 when the tag would leave its range (AO's [0, 1])."""
    return _SMALL_TAG_SCALE if spec.high < _TAG else 1.0


def _random(spec: ArrayField, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Random values of `spec`'s dtype in its range (at most `_SPAN` wide for a float)."""
    if np.issubdtype(np.dtype(spec.dtype), np.integer):
        return rng.integers(spec.low, spec.high + 1, shape, dtype=spec.dtype)
    return (spec.low + rng.random(shape) * min(spec.high - spec.low, _SPAN)).astype(spec.dtype)


def token_record(token: int, scene: str, height: int, width: int) -> dict:
    """A triplet record whose arrays are a pure function of `token` (tagged `token % 251`)."""
    rng = np.random.default_rng(token)
    tag = token % _TAG
    record = {spec.name: _random(spec, spec.shape(height, width), rng) for spec in ARRAYS}
    for spec in ARRAYS:
        record[spec.name].reshape(-1)[0] = tag / _tag_scale(spec)
    record["meta"] = {"scene": scene, "baseline": 0.1, "K": np.eye(3).tolist(), "pose": np.eye(3, 4).tolist(),
                      "nerf_version": "check", "render_seconds": 0.0, "token": int(token)}
    return record


def classify(arrays: dict, meta: dict) -> str:
    """'ok', 'mixed' (arrays from different writes) or 'torn' (arrays not what meta names)."""
    tags = {int(np.asarray(arrays[spec.name]).reshape(-1)[0] * _tag_scale(spec)) for spec in ARRAYS}
    if len(tags) > 1:
        return "mixed"
    expected = token_record(int(meta["token"]), meta["scene"], *np.asarray(arrays[ARRAYS[0].name]).shape[:2])
    same = all(np.array_equal(np.asarray(arrays[spec.name]), expected[spec.name]) for spec in ARRAYS)
    return "ok" if same else "torn"


def writer_loop(store: Store, coordinator, scene: str, stop: Callable[[], bool], rng: np.random.Generator) -> int:
    """Write token records until `stop()`; returns the number committed."""
    writer, done = Writer(store, coordinator), 0
    while not stop():
        record = token_record(int(rng.integers(1, 2**62)), scene, store.height, store.width)
        if writer.write(record, timeout=0.5) is not None:
            done += 1
    return done


def _writer_main(url: str, address: str, authkey_hex: str, scene: str, seconds: float) -> None:
    """Entry of a writer process (`python -m buffer.check writer ...`); writes for `seconds`
    (or until the parent kills it). The storage options come as JSON on stdin (not in argv,
    where other users could read credentials)."""
    storage_options = json.loads(sys.stdin.read() or "{}")
    client = CoordinatorClient(address, bytes.fromhex(authkey_hex))
    deadline = time.time() + seconds
    store = Store.open(url, storage_options=storage_options or None)
    writer_loop(store, client, scene, lambda: time.time() >= deadline, np.random.default_rng())


class _Writers:
    """K writers of scenes s0..s{K-1}: processes talking to a served coordinator, or threads
    when the store is memory:// (visible to this process only)."""

    LIFETIME = 3600.0  # writer processes outlive the test; they are killed at its end

    def __init__(self, coordinator: Coordinator, url: str, count: int, in_process: bool,
                 storage_options: dict | None = None) -> None:
        self.coordinator, self.url, self.in_process = coordinator, url, in_process
        self.storage_options = storage_options or {}
        self.scenes = [f"s{k}" for k in range(count)]
        self.stopped = threading.Event()
        self.server = None if in_process else CoordinatorServer(coordinator)
        self.workers: list = [self._start(k, name) for k, name in enumerate(self.scenes)]

    def _start(self, k: int, scene: str):
        if self.in_process:
            worker = threading.Thread(target=writer_loop, daemon=True, args=(
                self.coordinator.store, self.coordinator, scene, self.stopped.is_set, np.random.default_rng(k)))
            worker.start()
            return worker
        process = subprocess.Popen([sys.executable, "-m", "buffer.check", "writer", self.url, self.server.address,
                                    self.server.authkey.hex(), scene, repr(self.LIFETIME)], stdin=subprocess.PIPE)
        with process.stdin:
            process.stdin.write(json.dumps(self.storage_options).encode())
        return process

    def wait_started(self, timeout: float = 120.0) -> None:
        """Return once every writer has committed once (start-up is not part of the test)."""
        until = time.time() + timeout
        while time.time() < until:
            inserted = self.coordinator.stats()["scenes"]
            if all(inserted.get(name, {}).get("inserts", 0) for name in self.scenes):
                return
            time.sleep(0.05)

    def kill_first_mid_write(self) -> None:
        """SIGKILL writer s0 while it holds a lease (as far as timing allows), then restart it."""
        until = time.time() + 1.0
        while time.time() < until and not any(state == "writing" and name == "s0"
                                              for _, state, _, name in self.coordinator.index_table()):
            time.sleep(0.001)
        self.workers[0].send_signal(signal.SIGKILL)
        self.workers[0].wait()
        self.workers[0] = self._start(0, "s0")

    def stop(self) -> None:
        """Threads finish their write; processes are killed, mid-write or not (one more crash).
        Idempotent."""
        self.stopped.set()
        for worker in self.workers:
            if self.in_process:
                worker.join()
            elif worker.poll() is None:
                worker.send_signal(signal.SIGKILL)
                worker.wait()
        if self.server is not None:
            self.server.close()
            self.server = None


def _count_batch(batch: dict, counts: dict) -> None:
    for i, meta in enumerate(batch["meta"]):
        arrays = {spec.name: batch[spec.name][i].numpy().astype(spec.dtype, copy=False) for spec in ARRAYS}
        verdict = classify(arrays, meta)
        counts["reads"] += 1
        counts["torn"] += verdict == "torn"
        counts["mixed_versions"] += verdict == "mixed"


def audit(table: list[list], url: str, storage_options: dict | None = None) -> dict:
    """Check the store at `url` against a coordinator's `index_table()` (taken once no writer
    writes any more). lost_committed: ready slots that do not read back valid or that a rebuilt
    index lacks. A writer killed between its meta row and its commit leaves a complete sample that the
    rebuilt index lists although the coordinator never did: counted as uncommitted_complete
    (and those failing validation, which should never happen, as uncommitted_invalid)."""
    ready = {(slot, version) for slot, state, version, _ in table if state == "ready"}
    store = Store.open(url, storage_options=storage_options)
    rebuilt, _ = rebuild(store)
    rebuilt_ready = {(slot, version) for slot, state, version, _ in rebuilt.table() if state == "ready"}
    extra = rebuilt_ready - ready
    return {"lost_committed": len(ready - rebuilt_ready) + sum(
                read_valid(store, slot, version) is None for slot, version in ready),
            "uncommitted_complete": len(extra),
            "uncommitted_invalid": sum(read_valid(store, slot, version) is None for slot, version in extra)}


def passed(result: dict) -> bool:
    """The verdict on a `run_check` result: something was read, nothing torn, mixed or lost."""
    return result["reads"] > 0 and not (result["torn"] or result["mixed_versions"] or result["lost_committed"])


def run_check(location: str, writers: int = 2, seconds: float = 10.0, height: int = 32, width: int = 48,
              capacity: int = 32, batch_size: int = 4, min_reads: int = 1, storage_options: dict | None = None) -> dict:
    """Hammer a temporary buffer under `location` (path or fsspec URL, opened with the fsspec
    `storage_options`) for `seconds` (longer, up to 10x, until `min_reads` samples were read: a
    check that read nothing verified nothing, and on a busy machine the writers' first samples
    can take most of a short run), audit it, remove it; returns the counts. A local folder must
    exist (it is not created)."""
    base_fs, base = fsspec.core.url_to_fs(location, **(storage_options or {}))
    if isinstance(base_fs, LocalFileSystem) and not base_fs.isdir(base):
        raise BufferError(f"{location}: no such folder; give an existing folder of the store to test "
                          "(the check creates only its temporary buffer inside it)")
    url = location.rstrip("/") + f"/nsf-check-{uuid.uuid4().hex[:8]}"
    fs, fs_path = fsspec.core.url_to_fs(url, **(storage_options or {}))
    in_process = url.startswith("memory://")
    config = BufferConfig(url=url, capacity=capacity, height=height, width=width, min_fill=1,
                          lease_seconds=2.0, snapshot_seconds=1.0, seed=0, storage_options=dict(storage_options or {}))
    start = time.time()
    coordinator = Coordinator(config, Store.create(url, capacity, height, width, storage_options=storage_options))
    counts = {"reads": 0, "torn": 0, "mixed_versions": 0}
    team = None
    try:
        team = _Writers(coordinator, url, writers, in_process, storage_options)
        team.wait_started()
        begin, killed = time.time(), in_process
        reader = Reader(coordinator.store, coordinator, batch_size, prefetch=2)
        try:
            while time.time() < begin + seconds or (counts["reads"] < min_reads and time.time() < begin + 10 * seconds):
                if not killed and time.time() > begin + seconds / 2:
                    team.kill_first_mid_write()
                    killed = True
                try:
                    _count_batch(reader.next_batch(timeout=1.0), counts)
                except TimeoutError:
                    continue
        finally:
            reader.close()
        team.stop()
        time.sleep(config.lease_seconds + 0.2)  # let the leases of killed writers expire
        stats = coordinator.stats()
        return {**counts, "writes": stats["inserts"], **audit(coordinator.index_table(), url, storage_options),
                "expired_leases": stats["expired_leases"], "dropped_reads": reader.counts["dropped"],
                "seconds": round(time.time() - start, 2), "url": url}
    finally:
        if team is not None:
            team.stop()
        coordinator.close()
        if fs.exists(fs_path):
            fs.rm(fs_path, recursive=True)


if __name__ == "__main__":
    if len(sys.argv) == 7 and sys.argv[1] == "writer":
        _writer_main(sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5], float(sys.argv[6]))
    else:
        print(json.dumps(run_check(sys.argv[1] if len(sys.argv) > 1 else "nsf-check")))
