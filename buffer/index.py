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
    summary: dict = field(default_factory=dict)  # the writer's, lists frozen to tuples (see `_frozen`);
    # restored on open (`restore_rows`): its histograms only, as int32 rows of the restored columns


def _frozen(summary: dict) -> dict:
    """`summary` with its lists as tuples: the garbage collector stops tracking a tuple (and then
    a dict) of plain numbers, so a full buffer's summaries add nothing to a full collection,
    which stalls every call (the collection's cost at 100,000 slots: benchmarks/README.md,
    "One coordinator, many writers")."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in summary.items()}


def _has_hists(summary: dict) -> bool:
    """Whether `summary` holds a non-empty disparity histogram (a tuple, a list or a numpy row)."""
    hist = summary.get("disparity_hist")
    return hist is not None and len(hist) > 0


@dataclass
class Rows:
    """Columns of meta rows, what `Index.restore_rows` builds from (one entry per row, n rows):
    slot, version (int64 [n]), scene (int32 [n], a code into `scenes`), inserted (float64 [n],
    unix seconds), hist (bool [n]: the row's summary has histograms), disparity and ao (int32
    [n, bins]: the summary's histograms, zeros where hist is False)."""
    slot: np.ndarray
    version: np.ndarray
    scene: np.ndarray
    scenes: list[str]
    inserted: np.ndarray
    hist: np.ndarray
    disparity: np.ndarray
    ao: np.ndarray

    def __len__(self) -> int:
        return len(self.slot)

    def take(self, picks: np.ndarray) -> "Rows":
        """The rows at `picks` (indices or a bool mask), same scene codes."""
        return Rows(self.slot[picks], self.version[picks], self.scene[picks], self.scenes, self.inserted[picks],
                    self.hist[picks], self.disparity[picks], self.ao[picks])

    @staticmethod
    def join(first: "Rows", second: "Rows") -> "Rows":
        """The rows of both, `second`'s scene codes mapped to the joined names; ValueError when
        both have rows and their histogram columns differ in width."""
        if not len(second) or not len(first):
            return second if not len(first) else first
        if first.disparity.shape[1:] != second.disparity.shape[1:] or first.ao.shape[1:] != second.ao.shape[1:]:
            raise ValueError("meta rows with histograms of other lengths")
        scenes = list(first.scenes) + [name for name in second.scenes if name not in first.scenes]
        remap = np.array([scenes.index(name) for name in second.scenes], np.int32)
        return Rows(np.concatenate([first.slot, second.slot]), np.concatenate([first.version, second.version]),
                    np.concatenate([first.scene, remap[second.scene]]), scenes,
                    np.concatenate([first.inserted, second.inserted]), np.concatenate([first.hist, second.hist]),
                    np.concatenate([first.disparity, second.disparity]), np.concatenate([first.ao, second.ao]))

    @staticmethod
    def empty(disparity_bins: int = 0, ao_bins: int = 0) -> "Rows":
        return Rows(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int32), [], np.zeros(0),
                    np.zeros(0, bool), np.zeros((0, disparity_bins), np.int32), np.zeros((0, ao_bins), np.int32))

    @staticmethod
    def of_records(records: dict[int, dict], widths: tuple[int, int] | None = None) -> tuple["Rows", list[int]]:
        """(Rows of meta row records (slot -> record with a version), the slots refused): the
        histogram columns are `widths` (disparity, ao bins) wide, by default the lengths of the
        first record with histograms; a record whose histograms have other lengths is refused."""
        codes: dict[str, int] = {}
        widths = widths or next(((len(r["summary"]["disparity_hist"]), len(r["summary"].get("ao_hist") or ()))
                       for r in records.values() if _has_hists(r.get("summary") or {})), (0, 0))
        kept, refused, hists = [], [], []
        for slot, record in records.items():
            summary = record.get("summary") or {}
            has = _has_hists(summary)
            if has and (len(summary["disparity_hist"]), len(summary.get("ao_hist") or ())) != widths:
                refused.append(slot)
                continue
            kept.append((slot, int(record["version"]), codes.setdefault(str(record.get("scene", "")), len(codes)),
                         float(record.get("inserted", 0.0)), has))
            hists.append((summary["disparity_hist"], summary.get("ao_hist") or ()) if has else None)
        n = len(kept)
        disparity, ao = np.zeros((n, widths[0]), np.int32), np.zeros((n, widths[1]), np.int32)
        for i, pair in enumerate(hists):
            if pair is not None:
                disparity[i], ao[i] = pair
        columns = list(zip(*kept)) or [(), (), (), (), ()]
        rows = Rows(np.array(columns[0], np.int64), np.array(columns[1], np.int64), np.array(columns[2], np.int32),
                    list(codes), np.array(columns[3], np.float64), np.array(columns[4], bool), disparity, ao)
        return rows, refused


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
        if new.state == READY and _has_hists(new.summary):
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
            if _has_hists(old.summary):
                sums = self._hists[old.scene]
                sums[0] -= np.asarray(old.summary["disparity_hist"], np.int64)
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
    def restore_rows(self, rows: "Rows") -> list[int]:
        """Mark free slots ready from the columns of their meta rows (rebuilding on open), keeping
        the derived state per scene, in numpy, rather than per slot (`_set` per slot made opening
        a full 100,000-slot buffer take seconds). A restored slot's summary holds its histograms
        only (read-only int32 views of the columns: what the index uses). Rows of a scene whose
        histogram sums already have other lengths stay out; returns those slots. Call `renumber`
        after: it orders the ready slots by insert time."""
        refused: list[int] = []
        order = np.argsort(rows.scene, kind="stable")
        bounds = np.searchsorted(rows.scene[order], np.arange(len(rows.scenes) + 1))
        shapes = [rows.disparity.shape[1:], rows.ao.shape[1:]]
        for code, scene in enumerate(rows.scenes):
            members = order[bounds[code]:bounds[code + 1]]
            if not len(members):
                continue
            hist = members[rows.hist[members]]
            sums = self._hists.get(scene)
            if len(hist) and sums is not None and [a.shape for a in sums] != shapes:
                refused.extend(rows.slot[members].tolist())
                continue
            if len(hist):
                adds = [rows.disparity[hist].sum(0, dtype=np.int64), rows.ao[hist].sum(0, dtype=np.int64)]
                sums = self._hists.setdefault(scene, [np.zeros_like(a) for a in adds])
                sums[0] += adds[0]
                sums[1] += adds[1]
            slots = rows.slot[members]
            code_here = self._codes.setdefault(scene, len(self._codes))
            for slot, version, inserted, has, disparity, ao in zip(
                    slots.tolist(), rows.version[members].tolist(), rows.inserted[members].tolist(),
                    rows.hist[members].tolist(), rows.disparity[members], rows.ao[members]):
                self.slots[slot] = Slot(state=READY, version=version, scene=scene, inserted=inserted,
                                        summary={"disparity_hist": disparity, "ao_hist": ao} if has else {})
            self._ready_scene[slots] = code_here
            self._order[slots] = 0
            self._oldest.setdefault(scene, deque()).extend((0, slot) for slot in slots.tolist())
            self.next_version = max(self.next_version, int(rows.version[members].max()) + 1)
            self._ready += len(members)
            self._tally(READY, scene, len(members))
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
