"""`Writer`: puts triplet records (docs/interfaces.md "Triplet record") into the buffer.

Protocol per record: checksums and summary first (outside the lease), then lease
(slot, version) from the coordinator, clear the slot's meta row,
write the arrays, write the meta row (the record's meta + version, insert time, XXH3-64 of each
array, summary), then commit. A writer that dies part way leaves a cleared meta row, so a
rebuilt index never lists its slot; its lease expires and the slot returns to the pool.
"""
from __future__ import annotations

import time

from buffer.errors import BufferError
from buffer.stats import sample_summary
from buffer.store import ARRAYS, Store, checksum


class Writer:
    """`coordinator` is a `Coordinator` or any proxy with the same methods."""

    def __init__(self, store: Store, coordinator) -> None:
        self.store = store
        self.coordinator = coordinator

    def write(self, record: dict, timeout: float | None = None) -> int | None:
        """Store one record; returns its slot, or None when no lease came within `timeout` s."""
        meta = record.get("meta")
        if not isinstance(meta, dict) or not isinstance(meta.get("scene"), str) or not meta["scene"]:
            raise BufferError(f"{self.store.url}: record meta must be a dict with a non-empty 'scene' string")
        arrays = {name: record.get(name) for name in ARRAYS}
        self.store.check_arrays(arrays)
        nbytes = sum(arrays[name].nbytes for name in ARRAYS)
        summary = sample_summary(arrays, nbytes, float(meta.get("render_seconds", 0.0)))
        crc = {name: checksum(arrays[name]) for name in ARRAYS}
        pair = self.coordinator.lease(meta["scene"], timeout=timeout)
        if pair is None:
            return None
        slot, version = int(pair[0]), int(pair[1])
        row = dict(meta, slot=slot, version=version, inserted=time.time(), summary=summary, crc=crc)
        try:
            self.store.write_slot(slot, arrays, row)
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
