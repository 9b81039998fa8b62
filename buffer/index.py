"""`Index`: per-slot state of the buffer — free / writing / ready, versions, leases, eviction.

Not thread-safe on its own: the `Coordinator` serialises access. Times are unix seconds.
Versions come from one counter shared by all slots, so a (slot, version) pair names one
committed sample for the life of the store and is never reissued to the same slot.
Leases in flight are kept apart from the slots (a map slot -> version and a heap of
(deadline, slot, version)), so expiry and the next deadline cost O(log leases) per lease
that ends, not a scan of every slot; a heap entry of a lease that was committed or aborted
is dropped when it reaches the top.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field

FREE, WRITING, READY = "free", "writing", "ready"


@dataclass
class Slot:
    state: str = FREE
    version: int = 0
    scene: str = ""
    inserted: float = 0.0       # commit time (unix seconds)
    order: int = 0              # insert sequence number (for oldest-first and recency)
    sampled: int = 0            # times handed to a reader since commit
    summary: dict = field(default_factory=dict)


class Index:
    """Slots of one buffer; `acquire` picks a free slot or evicts one, balanced across scenes."""

    def __init__(self, capacity: int) -> None:
        self.slots = [Slot() for _ in range(capacity)]
        self.next_version = 1
        self.next_order = 0
        self.leased: dict[int, int] = {}  # slot -> version of every WRITING slot
        self._deadlines: list[tuple[float, int, int]] = []  # heap of (deadline, slot, version)

    # -- queries ---------------------------------------------------------------------------
    def ready(self) -> list[int]:
        return [i for i, s in enumerate(self.slots) if s.state == READY]

    def count(self, state: str) -> int:
        if state == WRITING:
            return len(self.leased)
        return sum(s.state == state for s in self.slots)

    def scene_counts(self, states: tuple[str, ...] = (READY,)) -> dict[str, int]:
        counts: dict[str, int] = {}
        for s in self.slots:
            if s.state in states:
                counts[s.scene] = counts.get(s.scene, 0) + 1
        return counts

    def is_current(self, slot: int, version: int) -> bool:
        s = self.slots[slot]
        return s.state == READY and s.version == version

    def _live_top(self) -> tuple[float, int, int] | None:
        """The earliest heap entry of a lease still in flight (stale entries popped)."""
        while self._deadlines:
            top = self._deadlines[0]
            if self.leased.get(top[1]) == top[2]:
                return top
            heapq.heappop(self._deadlines)
        return None

    def next_deadline(self) -> float | None:
        top = self._live_top()
        return None if top is None else top[0]

    # -- transitions -----------------------------------------------------------------------
    def victim(self, scene: str) -> int | None:
        """The slot a lease for `scene` gets: the lowest free slot, else the oldest ready slot of
        the most represented scene (counting slots being written; ties prefer `scene` itself,
        then the scene whose oldest sample is oldest). None when every slot is being written."""
        for i, s in enumerate(self.slots):
            if s.state == FREE:
                return i
        ready = [i for i, s in enumerate(self.slots) if s.state == READY]
        if not ready:
            return None
        counts = self.scene_counts((READY, WRITING))
        counts.setdefault(scene, 0)
        oldest: dict[str, int] = {}
        for i in ready:
            name = self.slots[i].scene
            if name not in oldest or self.slots[i].order < self.slots[oldest[name]].order:
                oldest[name] = i
        # only scenes with a ready slot can give one up
        best = max(oldest, key=lambda name: (counts[name], name == scene, -self.slots[oldest[name]].order))
        return oldest[best]

    def acquire(self, scene: str, now: float, lease_seconds: float) -> tuple[int, int, Slot | None] | None:
        """Lease a slot for `scene`: (slot, version, evicted ready Slot or None), or None."""
        slot = self.victim(scene)
        if slot is None:
            return None
        old = self.slots[slot]
        evicted = old if old.state == READY else None
        version = self.next_version
        self.next_version += 1
        self.slots[slot] = Slot(state=WRITING, version=version, scene=scene)
        self.leased[slot] = version
        heapq.heappush(self._deadlines, (now + lease_seconds, slot, version))
        return slot, version, evicted

    def commit(self, slot: int, version: int, now: float, summary: dict) -> bool:
        s = self.slots[slot]
        if s.state != WRITING or s.version != version:
            return False
        s.state, s.inserted, s.order, s.summary = READY, now, self.next_order, summary
        self.next_order += 1
        del self.leased[slot]
        return True

    def abort(self, slot: int, version: int) -> bool:
        s = self.slots[slot]
        if s.state != WRITING or s.version != version:
            return False
        self.slots[slot] = Slot(version=version)
        del self.leased[slot]
        return True

    def drop(self, slot: int, version: int) -> bool:
        """Free a ready slot found corrupt by a reader."""
        if not self.is_current(slot, version):
            return False
        self.slots[slot] = Slot(version=version)
        return True

    def expire(self, now: float) -> list[int]:
        """Free slots whose lease deadline has passed; returns them, earliest deadline first."""
        expired = []
        while (top := self._live_top()) is not None and top[0] <= now:
            _, slot, version = heapq.heappop(self._deadlines)
            del self.leased[slot]
            self.slots[slot] = Slot(version=version)
            expired.append(slot)
        return expired

    # -- persistence -----------------------------------------------------------------------
    def restore(self, slot: int, record: dict) -> None:
        """Mark `slot` ready from its meta row record (used when rebuilding on open)."""
        version = int(record["version"])
        self.slots[slot] = Slot(state=READY, version=version, scene=str(record.get("scene", "")),
                                inserted=float(record.get("inserted", 0.0)),
                                summary=dict(record.get("summary") or {}))
        self.next_version = max(self.next_version, version + 1)

    def renumber(self) -> None:
        """Give ready slots insert order numbers by insert time (after restoring them)."""
        ready = sorted(self.ready(), key=lambda i: (self.slots[i].inserted, self.slots[i].version))
        for order, i in enumerate(ready):
            self.slots[i].order = order
        self.next_order = len(ready)

    def table(self) -> list[list]:
        """[[slot, state, version, scene]] of every slot (to compare indexes; 0 and "" when free)."""
        return [[i, s.state, s.version if s.state != FREE else 0, s.scene] for i, s in enumerate(self.slots)]
