"""`Writer`: puts triplet records (docs/interfaces.md "Triplet record") into the buffer.

Protocol per record: summary first (outside the lease), then lease (slot, version) from the
coordinator, clear the slot's meta row, hash (XXH3-64) and write each array in turn, write
the meta row (the record's meta + version, insert time, summary, the hashes), then commit.
A writer that dies part way leaves a cleared meta row, so a rebuilt index never lists its
slot; its lease expires and the slot returns to the pool. A record with a bad array (dtype,
shape, NaN / negative disparity, AO outside [0, 1], a flat image: `buffer.validate`) is
refused before the lease: `RecordRejected`, counted per scene and reason by the coordinator.

lease_ahead=True (for a writer that writes sample after sample, such as a scene worker with
a served coordinator): each commit also takes the lease for the next sample of the same
scene (`commit_lease`), so a sample costs one coordinator round trip instead of two. The
held lease keeps one slot per writer out of the pool until the next write (its old sample
is evicted when the lease is taken); a held lease older than half of lease_seconds, or of
another scene, is given back and a fresh one taken; `close()` gives it back, and a writer
that dies without closing loses it to expiry like any lease.
"""
from __future__ import annotations

import time
from typing import Callable

from buffer.errors import BufferError, RecordRejected
from buffer.stats import sample_summary
from buffer.store import ARRAYS, Store
from buffer.validate import content_problem, layout_problem


class Writer:
    """`coordinator` is a `Coordinator` or any proxy with the same methods (`commit_lease`
    too when lease_ahead). `clock`: seconds by which a held lease ages (monotonic by default;
    a test passes its coordinator's clock)."""

    def __init__(self, store: Store, coordinator, lease_ahead: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.store = store
        self.coordinator = coordinator
        self.lease_ahead = lease_ahead
        self.clock = clock
        self._held: tuple[int, int, str, float] | None = None  # slot, version, scene, use-by on `clock`

    def _lease(self, scene: str, timeout: float | None) -> tuple[int, int] | None:
        """The held lease when it is for `scene` and fresh, else a new one from the coordinator."""
        held, self._held = self._held, None
        if held is not None:
            slot, version, held_scene, use_by = held
            if held_scene == scene and self.clock() < use_by:
                return slot, version
            self.coordinator.abort(slot, version)
        pair = self.coordinator.lease(scene, timeout=timeout)
        return None if pair is None else (int(pair[0]), int(pair[1]))

    def _commit(self, slot: int, version: int, summary: dict, scene: str) -> bool:
        if not self.lease_ahead:
            return bool(self.coordinator.commit(slot, version, summary))
        sent = self.clock()
        committed, following, lease_seconds = self.coordinator.commit_lease(slot, version, summary, scene)
        if following is not None:
            self._held = (int(following[0]), int(following[1]), scene, sent + float(lease_seconds) / 2)
        return bool(committed)

    def _check(self, scene: str, arrays: dict) -> None:
        """RecordRejected (counted by the coordinator under `scene` and the reason) unless the
        arrays fit the store and hold valid values (`buffer.validate`)."""
        problem = (layout_problem(arrays, ARRAYS, (self.store.height, self.store.width))
                   or content_problem(arrays))
        if problem is not None:
            reason, detail = problem
            self.coordinator.report_rejected(scene, 1, reason)
            raise RecordRejected(f"{self.store.url}: rejected a record of scene {scene!r} ({reason}): {detail}; "
                                 f"nothing of it was stored", reason)

    def write(self, record: dict, timeout: float | None = None) -> int | None:
        """Store one record; returns its slot, or None when no lease came within `timeout` s.
        RecordRejected for a record with a bad array (`buffer.validate`): nothing is stored."""
        meta = record.get("meta")
        if not isinstance(meta, dict) or not isinstance(meta.get("scene"), str) or not meta["scene"]:
            raise BufferError(f"{self.store.url}: record meta must be a dict with a non-empty 'scene' string")
        arrays = {name: record.get(name) for name in ARRAYS}
        self._check(meta["scene"], arrays)
        nbytes = sum(arrays[name].nbytes for name in ARRAYS)
        summary = sample_summary(arrays, nbytes, float(meta.get("render_seconds", 0.0)))
        pair = self._lease(meta["scene"], timeout)
        if pair is None:
            return None
        slot, version = pair
        row = dict(meta, slot=slot, version=version, inserted=time.time(), summary=summary)
        try:
            self.store.write_slot(slot, arrays, row, checksums=True)
        except BaseException as e:
            self.coordinator.abort(slot, version)
            if isinstance(e, BufferError):
                raise
            if isinstance(e, OSError):
                raise BufferError(f"{self.store.url}: writing slot {slot} failed ({e}); free space on the "
                                  f"store or fix its permissions (committed samples are intact)") from None
            raise
        if not self._commit(slot, version, summary, meta["scene"]):
            raise BufferError(f"{self.store.url}: the lease on slot {slot} expired before its commit; "
                              f"raise lease_seconds (writing took longer than the lease)")
        return slot

    def close(self) -> None:
        """Give back the lease held for the next sample (lease_ahead), if any."""
        held, self._held = self._held, None
        if held is not None:
            self.coordinator.abort(held[0], held[1])
