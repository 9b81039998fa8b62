"""`Index`: per-slot state of the buffer — free / writing / ready, versions, leases, eviction.

Not thread-safe on its own: the `Coordinator` serialises access. Times are unix seconds.
Versions come from one counter shared by all slots, so a (slot, version) pair names one
committed sample for the life of the store and is never reissued to the same slot.
Leases in flight are kept apart from the slots (a map slot -> version and a heap of
(deadline, slot, version)), so expiry and the next deadline cost O(log leases) per lease
that ends, not a scan of every slot; a heap entry of a lease that was committed or aborted
is dropped when it reaches the top.

Every state change goes through `_set`, which also keeps what leases, samplers and stats ask
for without a scan of the slots: a heap of free slots (the lowest free one first), per scene
the ready and writing counts, its ready slots in insert order (the oldest first, for
eviction) and the sums of their summaries' histograms, a heap of scenes by (slots held, oldest
ready sample) for the eviction choice, and numpy arrays of each slot's scene code (-1 unless
ready) and insert order, which samplers filter in C. Heap and queue entries that no longer
hold are dropped when they reach the front. A lease then costs O(log capacity + log scenes),
a sample O(capacity) in numpy, `stats` O(scenes).
"""
from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass, field

import numpy as np

FREE, WRITING, READY = "free", "writing", "ready"


@dataclass(slots=True)
class Slot:
    state: str = FREE
    version: int = 0
    scene: str = ""
    inserted: float = 0.0       # commit time (unix seconds)
    order: int = 0              # insert sequence number (for oldest-first and recency)
    sampled: int = 0            # times handed to a reader since commit
    summary: dict = field(default_factory=dict)  # the writer's, lists frozen to tuples (see `_frozen`)


def _frozen(summary: dict) -> dict:
    """`summary` with its lists as tuples: the garbage collector stops tracking a tuple (and then
    a dict) of plain numbers, so a full buffer's summaries add nothing to a full collection,
    which stalls every call (the collection's cost at 100,000 slots: benchmarks/README.md,
    "One coordinator, many writers")."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in summary.items()}


class Index:
    """Slots of one buffer; `acquire` picks a free slot or evicts one, balanced across scenes."""

    def __init__(self, capacity: int) -> None:
        self.slots = [Slot() for _ in range(capacity)]
        self.next_version = 1
        self.next_order = 0
        self.leased: dict[int, int] = {}  # slot -> version of every WRITING slot
        self._deadlines: list[tuple[float, int, int]] = []  # heap of (deadline, slot, version)
        self.quarantined: dict[int, int] = {}  # slot -> version of its damaged sample, until a commit rewrites it
        self._free = list(range(capacity))  # heap of slots that were FREE when pushed
        self._counts: dict[str, dict[str, int]] = {READY: {}, WRITING: {}}  # state -> scene -> slots (> 0)
        self._oldest: dict[str, deque[tuple[int, int]]] = {}  # scene -> (order, slot) of its ready slots, oldest first
        self._hists: dict[str, list[np.ndarray]] = {}  # scene -> [disparity, ao] sums over its ready summaries
        self._donors: list[tuple[int, int, str]] = []  # heap of (-slots held, oldest ready order, scene)
        self._codes: dict[str, int] = {}  # scene -> code in `_ready_scene`
        self._ready_scene = np.full(capacity, -1, np.int32)  # [N] scene code of a ready slot, else -1
        self._order = np.zeros(capacity, np.int64)  # [N] insert order of a ready slot
        self._ready = 0

    # -- bookkeeping -----------------------------------------------------------------------
    def _tally(self, state: str, scene: str, step: int) -> None:
        counts = self._counts[state]
        n = counts.get(scene, 0) + step
        if n:
            counts[scene] = n
        else:
            del counts[scene]

    def _set(self, slot: int, new: Slot) -> None:
        """Put `new` in `slot`, keeping the derived state. A ready `new` whose summary histograms
        do not match the lengths of its scene's sums raises ValueError before anything changes."""
        add = None
        if new.state == READY and new.summary.get("disparity_hist"):
            add = [np.asarray(new.summary["disparity_hist"], np.int64), np.asarray(new.summary["ao_hist"], np.int64)]
            sums = self._hists.get(new.scene)
            if sums is not None and [a.shape for a in add] != [a.shape for a in sums]:
                raise ValueError(f"summary histograms of {[len(a) for a in add]} bins, the buffer's have "
                                 f"{[len(a) for a in sums]}")
        old = self.slots[slot]
        if old.state == READY:
            self._ready -= 1
            self._tally(READY, old.scene, -1)
            self._ready_scene[slot] = -1
            hist = old.summary.get("disparity_hist")
            if hist:
                sums = self._hists[old.scene]
                sums[0] -= np.asarray(hist, np.int64)
                sums[1] -= np.asarray(old.summary["ao_hist"], np.int64)
        elif old.state == WRITING:
            self._tally(WRITING, old.scene, -1)
        self.slots[slot] = new
        if new.state == FREE:
            heapq.heappush(self._free, slot)
        elif new.state == WRITING:
            self._tally(WRITING, new.scene, 1)
        else:
            self._ready += 1
            self._tally(READY, new.scene, 1)
            self._ready_scene[slot] = self._codes.setdefault(new.scene, len(self._codes))
            self._order[slot] = new.order
            self._oldest.setdefault(new.scene, deque()).append((new.order, slot))
            if add is not None:
                sums = self._hists.setdefault(new.scene, [np.zeros_like(a) for a in add])
                sums[0] += add[0]
                sums[1] += add[1]
        for scene in {old.scene, new.scene}:
            self._push_donor(scene)

    def _held(self, scene: str) -> int:
        return self._counts[READY].get(scene, 0) + self._counts[WRITING].get(scene, 0)

    def _push_donor(self, scene: str) -> None:
        """Enter `scene`'s current (slots held, oldest ready order) in the donor heap, if it has a
        ready slot; rebuild the heap once stale entries outnumber the live ones."""
        slot = self._oldest_ready(scene)
        if slot is not None:
            heapq.heappush(self._donors, (-self._held(scene), self.slots[slot].order, scene))
        if len(self._donors) > 4 * len(self._counts[READY]) + 64:
            self._donors = [(-self._held(name), self.slots[self._oldest_ready(name)].order, name)
                            for name in self._counts[READY]]
            heapq.heapify(self._donors)

    def _top_donor(self) -> tuple[int, str] | None:
        """(slots held, scene) of the scene holding most slots with a ready one (ties: the one
        whose oldest ready sample is oldest); stale heap entries popped."""
        while self._donors:
            held, order, scene = self._donors[0]
            slot = self._oldest_ready(scene)
            if slot is not None and -held == self._held(scene) and self.slots[slot].order == order:
                return -held, scene
            heapq.heappop(self._donors)
        return None

    def _oldest_ready(self, scene: str) -> int | None:
        """The ready slot of `scene` inserted first (stale queue entries dropped), or None."""
        queue = self._oldest.get(scene)
        while queue:
            order, slot = queue[0]
            s = self.slots[slot]
            if s.state == READY and s.order == order and s.scene == scene:
                return slot
            queue.popleft()
        return None

    # -- queries ---------------------------------------------------------------------------
    def ready(self) -> list[int]:
        return self.ready_array().tolist()

    def ready_array(self) -> np.ndarray:
        """Ready slots in slot order (int64 [ready])."""
        return np.flatnonzero(self._ready_scene >= 0)

    def ready_of(self, scene: str) -> np.ndarray:
        """Ready slots of `scene` in slot order (int64 [ready of scene])."""
        code = self._codes.get(scene)
        return np.flatnonzero(self._ready_scene == code) if code is not None else np.zeros(0, np.int64)

    def orders(self, slots: np.ndarray) -> np.ndarray:
        """Insert order numbers of ready `slots` (int64, same shape)."""
        return self._order[slots]

    def count(self, state: str) -> int:
        if state == WRITING:
            return len(self.leased)
        if state == READY:
            return self._ready
        return len(self.slots) - self._ready - len(self.leased)

    def scene_counts(self, states: tuple[str, ...] = (READY,)) -> dict[str, int]:
        counts: dict[str, int] = {}
        for state in states:
            for scene, n in self._counts[state].items():
                counts[scene] = counts.get(scene, 0) + n
        return counts

    def ready_hists(self, scene: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(disparity, ao) histogram sums (int64) over the ready slots of `scene` whose summary
        has a disparity histogram; None when none has."""
        sums = self._hists.get(scene)
        return None if sums is None else (sums[0].copy(), sums[1].copy())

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
        while self._free:
            if self.slots[self._free[0]].state == FREE:
                return self._free[0]
            heapq.heappop(self._free)
        top = self._top_donor()  # only scenes with a ready slot can give one up
        if top is None:
            return None
        held, donor = top
        if scene in self._counts[READY] and self._held(scene) == held:
            donor = scene
        return self._oldest_ready(donor)

    def acquire(self, scene: str, now: float, lease_seconds: float) -> tuple[int, int, Slot | None] | None:
        """Lease a slot for `scene`: (slot, version, evicted ready Slot or None), or None."""
        slot = self.victim(scene)
        if slot is None:
            return None
        old = self.slots[slot]
        evicted = old if old.state == READY else None
        version = self.next_version
        self.next_version += 1
        self._set(slot, Slot(state=WRITING, version=version, scene=scene))
        self.leased[slot] = version
        heapq.heappush(self._deadlines, (now + lease_seconds, slot, version))
        return slot, version, evicted

    def commit(self, slot: int, version: int, now: float, summary: dict) -> bool:
        s = self.slots[slot]
        if s.state != WRITING or s.version != version:
            return False
        self._set(slot, Slot(state=READY, version=version, scene=s.scene, inserted=now, order=self.next_order,
                             summary=_frozen(summary)))
        self.next_order += 1
        del self.leased[slot]
        self.quarantined.pop(slot, None)
        return True

    def adopt(self, slot: int, version: int, scene: str) -> bool:
        """Take on lease (slot, version) of `scene` issued by an earlier coordinator of the store
        (one that died while the writer wrote): only for a slot free since this index was built,
        never leased, expired or quarantined here, so no other writer can have been given it."""
        s = self.slots[slot]
        if s.state != FREE or s.version != 0 or slot in self.quarantined:
            return False
        self._set(slot, Slot(state=WRITING, version=version, scene=scene))
        self.leased[slot] = version
        self.next_version = max(self.next_version, version + 1)
        return True

    def abort(self, slot: int, version: int) -> bool:
        s = self.slots[slot]
        if s.state != WRITING or s.version != version:
            return False
        self._set(slot, Slot(version=version))
        del self.leased[slot]
        return True

    def drop(self, slot: int, version: int) -> bool:
        """Quarantine a ready slot found damaged by a reader: it is freed (never sampled again)
        and listed in `quarantined` until a commit rewrites it."""
        if not self.is_current(slot, version):
            return False
        self._set(slot, Slot(version=version))
        self.quarantined[slot] = version
        return True

    def expire(self, now: float) -> list[int]:
        """Free slots whose lease deadline has passed; returns them, earliest deadline first."""
        expired = []
        while (top := self._live_top()) is not None and top[0] <= now:
            _, slot, version = heapq.heappop(self._deadlines)
            del self.leased[slot]
            self._set(slot, Slot(version=version))
            expired.append(slot)
        return expired

    # -- persistence -----------------------------------------------------------------------
    def restore_all(self, records: dict[int, dict]) -> list[int]:
        """Mark free slots ready from their meta row records (slot -> record; rebuilding on
        open), keeping the derived state per scene rather than per slot (`_set` per slot made
        opening a full 100,000-slot buffer take seconds). A record whose summary histograms
        differ in length from its scene's sums stays out; returns those slots. Call `renumber`
        after: it orders the ready slots by insert time."""
        by_scene: dict[str, list[tuple[int, Slot]]] = {}
        for slot, record in records.items():
            new = Slot(state=READY, version=int(record["version"]), scene=str(record.get("scene", "")),
                       inserted=float(record.get("inserted", 0.0)), summary=_frozen(record.get("summary") or {}))
            by_scene.setdefault(new.scene, []).append((slot, new))
        refused: list[int] = []
        for scene, group in by_scene.items():
            with_hists = [(slot, new) for slot, new in group if new.summary.get("disparity_hist")]
            if with_hists:
                sums = self._hists.get(scene)
                first = with_hists[0][1].summary
                lengths = ((len(sums[0]), len(sums[1])) if sums is not None
                           else (len(first["disparity_hist"]), len(first["ao_hist"])))
                bad = {slot for slot, new in with_hists
                       if (len(new.summary["disparity_hist"]), len(new.summary.get("ao_hist") or ())) != lengths}
                refused.extend(bad)
                group = [(slot, new) for slot, new in group if slot not in bad]
                adds = [np.array([new.summary[key] for slot, new in with_hists if slot not in bad], np.int64).sum(0)
                        for key in ("disparity_hist", "ao_hist")]
                sums = self._hists.setdefault(scene, [np.zeros_like(a) for a in adds])
                sums[0] += adds[0]
                sums[1] += adds[1]
            if not group:
                continue
            code = self._codes.setdefault(scene, len(self._codes))
            queue = self._oldest.setdefault(scene, deque())
            for slot, new in group:
                self.slots[slot] = new
                self._ready_scene[slot] = code
                self._order[slot] = new.order
                queue.append((new.order, slot))
                self.next_version = max(self.next_version, new.version + 1)
            self._ready += len(group)
            self._tally(READY, scene, len(group))
            self._push_donor(scene)
        if 2 * self._ready > len(self._free):  # most of the free-slot heap is stale now
            self._free = [slot for slot in self._free if self.slots[slot].state == FREE]
            heapq.heapify(self._free)
        return refused

    def renumber(self) -> None:
        """Give ready slots insert order numbers by insert time (after restoring them)."""
        ready = sorted(self.ready(), key=lambda i: (self.slots[i].inserted, self.slots[i].version))
        self._oldest = {}
        for order, i in enumerate(ready):
            s = self.slots[i]
            s.order = order
            self._order[i] = order
            self._oldest.setdefault(s.scene, deque()).append((order, i))
        self.next_order = len(ready)
        self._donors = []
        for scene in self._counts[READY]:
            self._push_donor(scene)

    def table(self) -> list[list]:
        """[[slot, state, version, scene]] of every slot (to compare indexes; 0 and "" when free)."""
        return [[i, s.state, s.version if s.state != FREE else 0, s.scene] for i, s in enumerate(self.slots)]
