"""`Coordinator`: the one index of a buffer — leases, commits, eviction, sampling, rate limiting.

A plain thread-safe object; every argument and return value is a plain msgpack-able value so
it can run in-process, behind `buffer.service` (a local socket) or as a Ray actor unchanged
(give that actor max_concurrency > 1: `lease` and `sample` block). No image bytes pass
through it. On construction it rebuilds its index from the store's meta rows and restores the
counters of the last snapshot; a daemon thread writes a counter snapshot every
`snapshot_seconds` of real time. Each opening of a store is a new generation (one more than
the snapshot's or any version's in the meta rows, recorded by a snapshot before the first
lease), and its versions start at generation << GENERATION_SHIFT: a restarted coordinator never
reissues a (slot, version) that a coordinator before it leased, committed or not. Timeouts
are seconds; None waits without limit. Times
(lease deadlines, timeouts, blocked seconds, sample ages, counter history) come from `clock`
(`buffer.clock`; unix seconds by default), which tests replace to move time without sleeping.
"""
from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from buffer import digest, stats as stats_mod
from buffer.rebuild import rebuild
from buffer.clock import Clock, WallClock
from buffer.config import BufferConfig
from buffer.errors import BufferError
from buffer.index import READY, WRITING
from buffer.ratelimit import RateLimiter
from buffer.sampling import make_sampler
from buffer.store import Store


GENERATION_SHIFT = 32   # versions of generation g are g << 32 onwards


def _generation(snapshot: dict, next_version: int) -> int:
    """The generation of a coordinator opening a store whose last snapshot is `snapshot` ({}:
    none) and whose rebuilt index would issue `next_version` next: one more than any before
    (the snapshot's, or the highest version in the meta rows), 0 for a store never opened."""
    if not snapshot and next_version <= 1:
        return 0
    return max(int(snapshot.get("generation", 0)), (next_version - 1) >> GENERATION_SHIFT) + 1


class Coordinator:
    def __init__(self, config: BufferConfig, store: Store | None = None, clock: Clock | None = None) -> None:
        self.config = config
        self.clock = clock if clock is not None else WallClock()
        self.store = store if store is not None else Store.open_or_create(config)
        shape = (self.store.capacity, self.store.height, self.store.width)
        if shape != (config.capacity, config.height, config.width):
            raise BufferError(f"{self.store.url}: store holds capacity {shape[0]}, height {shape[1]}, width {shape[2]} "
                              f"but the config asks for capacity {config.capacity}, height {config.height}, "
                              f"width {config.width}")
        self.index, self.counters = rebuild(self.store, self.clock.now())
        self.counters.history_seconds = config.snapshot_seconds
        snapshot = self.store.read_snapshot() or {}
        self.generation = _generation(snapshot, self.index.next_version)
        self.index.next_version = max(self.index.next_version, self.generation << GENERATION_SHIFT)
        self.kept: dict = dict(snapshot.get("kept") or {})   # what the last snapshot's `keeper` returned
        self.keeper: Callable[[], dict] | None = None
        # a reopened buffer's content counts as inserted
        self.limiter = RateLimiter(config.min_fill, config.samples_per_insert, config.spi_error_margin,
                                   inserted=self.index.count(READY))
        self.sampler = make_sampler(config.sampler, config.recency_half_life)
        self.rng = np.random.default_rng(config.seed)
        self.cond = threading.Condition()
        self.closed = False
        self._snapshot_error: str | None = None
        self.snapshot()   # records this generation before any lease is issued
        self._snapshotter = threading.Thread(target=self._snapshot_loop, name="buffer-snapshot", daemon=True)
        self._snapshotter.start()

    # -- helpers (call with self.cond held) ------------------------------------------------
    def _expire(self, now: float) -> None:
        expired = self.index.expire(now)
        if expired:
            self.counters.add("expired_leases", len(expired))
            self.cond.notify_all()

    def _wait(self, deadline: float | None) -> bool:
        """Wait for a change (or the next lease deadline); False once `deadline` has passed."""
        now = self.clock.now()
        if self.closed:
            raise BufferError(f"{self.store.url}: the buffer coordinator is closed")
        if deadline is not None and now >= deadline:
            return False
        wake = [t for t in (deadline, self.index.next_deadline()) if t is not None]
        self.clock.wait(self.cond, max(0.0, min(wake) - now) + 1e-3 if wake else None)
        return True

    # -- writers ---------------------------------------------------------------------------
    def lease(self, scene: str, timeout: float | None = None) -> list[int] | None:
        """A [slot, version] to write a sample of `scene` into, or None after `timeout` seconds.
        Blocks while the rate limiter holds inserts back or every slot is being written."""
        scene = str(scene)
        start = self.clock.now()
        deadline = None if timeout is None else start + timeout
        with self.cond:
            while True:
                now = self.clock.now()
                self._expire(now)
                pending = self.index.count(WRITING)
                if self.limiter.can_insert(self.index.count(READY), pending):
                    got = self.index.acquire(scene, now, self.config.lease_seconds)
                    if got is not None:
                        slot, version, evicted = got
                        if evicted is not None:
                            self.counters.evicted(evicted.sampled)
                        self.counters.add("leases")
                        self.counters.add("insert_blocked_seconds", now - start)
                        return [slot, version]
                if not self._wait(deadline):
                    self.counters.add("insert_blocked_seconds", self.clock.now() - start)
                    return None

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        """Publish a written slot; False if its lease had expired (the sample is then lost).
        A lease from a coordinator of this store that died (this one rebuilt the index after it)
        is taken on when its slot was not given to anyone since and holds the writer's complete
        meta row; one whose meta row this index was rebuilt from is published already (True)."""
        slot, version = int(slot), int(version)
        with self.cond:
            now = self.clock.now()
            self._expire(now)
            if self.index.is_current(slot, version):
                return True
            if not (self.index.commit(slot, version, now, dict(summary or {}))
                    or self._adopt(slot, version, now, dict(summary or {}))):
                return False
            scene = self.index.slots[slot].scene
            self.limiter.on_insert()
            self.counters.add("inserts", scene=scene)
            self.counters.add("bytes_written", int((summary or {}).get("bytes", 0)), scene=scene)
            self.cond.notify_all()
            return True

    def _adopt(self, slot: int, version: int, now: float, summary: dict) -> bool:
        """Commit (slot, version), a lease this coordinator never issued, if the slot's meta row
        on the store names that version (the writer finished it) and `Index.adopt` takes it."""
        if self.index.slots[slot].version != 0:  # leased here since the rebuild: not an inherited lease
            return False
        try:
            record = self.store.read_meta(slot)
        except BufferError:
            return False
        if record is None or int(record.get("version", -1)) != version:
            return False
        return (self.index.adopt(slot, version, str(record.get("scene", "")))
                and self.index.commit(slot, version, now, summary))

    def abort(self, slot: int, version: int) -> bool:
        """Give a leased slot back unwritten (a failed write); it becomes free."""
        with self.cond:
            done = self.index.abort(int(slot), int(version))
            if done:
                self.counters.add("aborted")
                self.cond.notify_all()
            return done

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        """Count `count` records of `scene` refused for `reason` (a writer's `common.record.record_problem`
        reason, or a quality gate's): per scene and reason in `stats()`."""
        with self.cond:
            self.counters.rejected(str(scene), str(reason), int(count))

    # -- readers ---------------------------------------------------------------------------
    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        """`batch_size` [slot, version] pairs of ready slots ([] after `timeout` seconds)."""
        batch_size = int(batch_size)
        if batch_size <= 0:
            raise BufferError(f"batch size must be positive, got {batch_size}")
        if not self.limiter.stall_free(batch_size):
            raise BufferError(f"spi_error_margin {self.config.spi_error_margin} is too small for batches of "
                              f"{batch_size} at samples_per_insert {self.config.samples_per_insert}: readers and "
                              f"writers could both block; raise it to at least "
                              f"{(self.config.samples_per_insert + batch_size) / 2}")
        start = self.clock.now()
        deadline = None if timeout is None else start + timeout
        with self.cond:
            while True:
                now = self.clock.now()
                self._expire(now)
                if self.limiter.can_sample(self.index.count(READY), batch_size):
                    break
                if not self._wait(deadline):
                    self.counters.add("sample_blocked_seconds", self.clock.now() - start)
                    return []
            picks = self.sampler(self.index, batch_size, self.rng)
            ages = []
            for slot in picks:
                s = self.index.slots[slot]
                s.sampled += 1
                ages.append(now - s.inserted)
                self.counters.add("samples", scene=s.scene)
            self.counters.sampled(ages)
            self.counters.add("sample_blocked_seconds", now - start)
            self.limiter.on_sample(batch_size)
            self.cond.notify_all()
            return [[slot, self.index.slots[slot].version] for slot in picks]

    def report_reads(self, failed: list[list[int]]) -> None:
        """Readers report [slot, version] pairs that failed validation. A pair still current in
        the index is a damaged sample: its slot is quarantined (freed, so never sampled again, and
        listed in stats()["quarantined"] until a commit rewrites it); an outdated one was overwritten."""
        with self.cond:
            for slot, version in failed:
                if self.index.drop(int(slot), int(version)):
                    self.counters.add("failed_validation")
                    self.cond.notify_all()
                    print(f"warning: buffer {self.store.url}: slot {slot} (version {version}) failed validation "
                          f"(a chunk missing, torn or not matching its checksum); quarantined, the other samples "
                          f"are used; `nsf buffer verify {self.store.url}` checks every slot", file=sys.stderr,
                          flush=True)
                else:
                    self.counters.add("overwritten_reads")

    def is_current(self, slot: int, version: int) -> bool:
        with self.cond:
            return self.index.is_current(int(slot), int(version))

    # -- state -----------------------------------------------------------------------------
    def stats(self) -> dict:
        with self.cond:
            now = self.clock.now()
            self._expire(now)
            self.counters.tick(now, self.index.count(READY))
            out = stats_mod.summarize(self.index, self.counters, self.store.describe(),
                                      self.config.samples_per_insert, now)
        out["snapshot_error"] = self._snapshot_error
        out["generation"] = self.generation
        return out

    def index_table(self) -> list[list]:
        """[[slot, state, version, scene]] per slot (compare with a rebuilt index)."""
        with self.cond:
            self._expire(self.clock.now())
            return self.index.table()

    def snapshot(self) -> None:
        """Write the counters to the store now (also done every snapshot_seconds and on opening),
        with this coordinator's generation and what `keeper` (set by the coordinator's owner, e.g.
        the job hub: a plain msgpack-able dict) returns, read back as `kept` on the next open
        (without a keeper the `kept` of the last snapshot is carried on)."""
        with self.cond:
            now = self.clock.now()
            self.counters.tick(now, self.index.count(READY))
            snap = self.counters.to_snapshot(now, self.index.next_version)
            snap["quarantined"] = sorted([slot, version] for slot, version in self.index.quarantined.items())
        snap["target_samples_per_insert"] = self.config.samples_per_insert
        snap["generation"] = self.generation
        snap["kept"] = self.keeper() if self.keeper is not None else self.kept
        try:
            self.store.write_snapshot(snap)
            self._snapshot_error = None
        except (OSError, BufferError) as e:  # counters only (a store error, a snapshot too large): never
            self._snapshot_error = str(e)    # stop the job for them; stats() shows it as snapshot_error

    def _snapshot_loop(self) -> None:
        due = time.monotonic() + self.config.snapshot_seconds
        while True:
            with self.cond:
                while not self.closed and time.monotonic() < due:
                    self.cond.wait(due - time.monotonic())
                if self.closed:
                    return
            self.snapshot()
            due = time.monotonic() + self.config.snapshot_seconds

    def close(self) -> None:
        """Write a last snapshot and the row digest (`buffer.digest`: what makes the next open of
        a large local buffer fast), wake every waiter (they raise BufferError) and stop."""
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self.cond.notify_all()
        self._snapshotter.join()
        self.snapshot()
        try:
            digest.refresh(self.store)
        except OSError as e:  # the next open only reads every row: never fail the close for it
            self._snapshot_error = f"row digest not written ({e})"
