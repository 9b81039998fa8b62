"""`Writer`: puts triplet records (docs/interfaces.md "Triplet record") into the buffer.

Protocol per record: summary first (outside the lease), then lease (slot, version) from the
coordinator, clear the slot's meta row, hash (XXH3-64) and write each array in turn, write
the meta row (the record's meta + version, insert time, summary, the hashes), then commit.
A writer that dies part way leaves a cleared meta row, so a rebuilt index never lists its
slot; its lease expires and the slot returns to the pool. A record with a bad array (dtype,
shape, NaN / negative disparity, AO outside [0, 1], a flat image: `common.record`) is
refused before the lease: `RecordRejected`, counted per scene and reason by the coordinator.
A lease is taken only once the record is ready to be written (never held ahead of it), so a
coordinator restarted meanwhile finds the slot's meta row cleared and takes the lease on.
"""
from __future__ import annotations

import time

from buffer.errors import BufferError, RecordRejected
from buffer.stats import sample_summary
from buffer.store import Store
from common.record import NAMES, record_problem


class Writer:
    """`coordinator` is a `Coordinator` or any proxy with the same methods (`buffer.remote.
    CoordinatorAPI`)."""

    def __init__(self, store: Store, coordinator) -> None:
        self.store = store
        self.coordinator = coordinator

    def _check(self, scene: str, arrays: dict) -> None:
        """RecordRejected (counted by the coordinator under `scene` and the reason) unless the
        arrays fit the store and hold valid values (`common.record.record_problem`)."""
        problem = record_problem(arrays, self.store.height, self.store.width)
        if problem is not None:
            reason, detail = problem
            self.coordinator.report_rejected(scene, 1, reason)
            raise RecordRejected(f"{self.store.url}: rejected a record of scene {scene!r} ({reason}): {detail}; "
                                 f"nothing of it was stored", reason)

    def write(self, record: dict, timeout: float | None = None) -> int | None:
        """Store one record; returns its slot, or None when no lease came within `timeout` s.
        RecordRejected for a record with a bad array (`common.record`): nothing is stored."""
        meta = record.get("meta")
        if not isinstance(meta, dict) or not isinstance(meta.get("scene"), str) or not meta["scene"]:
            raise BufferError(f"{self.store.url}: record meta must be a dict with a non-empty 'scene' string")
        arrays = {name: record.get(name) for name in NAMES}
        self._check(meta["scene"], arrays)
        nbytes = sum(arrays[name].nbytes for name in NAMES)
        summary = sample_summary(arrays, nbytes, float(meta.get("render_seconds", 0.0)))
        pair = self.coordinator.lease(meta["scene"], timeout=timeout)
        if pair is None:
            return None
        slot, version = int(pair[0]), int(pair[1])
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
        if not self.coordinator.commit(slot, version, summary):
            raise BufferError(f"{self.store.url}: the lease on slot {slot} expired before its commit; "
                              f"raise lease_seconds (writing took longer than the lease)")
        return slot
