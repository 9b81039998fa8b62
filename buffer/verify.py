"""Damaged slots of a buffer: found cheaply whenever an index is rebuilt (`scan`), or by reading
every row and chunk (`verify`, behind `nsf buffer verify`).

A slot is ``ok`` (its meta row names a version and every sample chunk is there and, when read,
decodes and matches the row's XXH3-64), ``empty`` (no meta row, or an empty one: free, or its
writer died before writing the row) or damaged, with one of `PROBLEMS`: ``unreadable meta``
(the row chunk cannot be read or decoded, or names no version), ``missing chunk`` (a sample
array's chunk is gone), ``torn`` (a chunk that cannot be read or does not decode to the
array's size: truncated, say) or ``checksum mismatch`` (it decodes to other bytes than the
row's checksum). The scan on open sees the first two (a row read per slot held, but those the
row digest vouches for unchanged since it read them: `buffer.digest`, and one listing per array
for every row, no sample chunk read); a reader meets the other two when it samples the slot, and
the coordinator quarantines it then. A damaged slot is quarantined: free, so writers reuse it,
and never sampled; nothing of it is deleted. `verify(repair=True)` clears the meta rows of the
damaged slots (their sample chunks stay), so every later index sees them as plain free slots.
"""
from __future__ import annotations

import numpy as np

from buffer.digest import held_rows
from buffer.index import Rows
from buffer.store import CHECKSUM_KEY, Store, checksum
from common.record import CHECKSUM_ORDER, NAMES

UNREADABLE_META, MISSING_CHUNK, TORN, CHECKSUM_MISMATCH = "unreadable meta", "missing chunk", "torn", "checksum mismatch"
PROBLEMS = (UNREADABLE_META, MISSING_CHUNK, TORN, CHECKSUM_MISMATCH)
_LISTED = 5  # damaged slots a warning line names


def _row_problem(record) -> str | None:
    """UNREADABLE_META for a row that did not decode or names no version, else None."""
    if isinstance(record, Exception) or (isinstance(record, dict) and "version" not in record):
        return UNREADABLE_META
    return None


def _version(record) -> int:
    return int(record["version"]) if isinstance(record, dict) and "version" in record else 0


def scan(store: Store) -> tuple[Rows, dict[int, tuple[str, int]]]:
    """(the rows of every slot that looks whole, slot -> (problem, version or 0) of every damaged
    one) from the held meta rows (`buffer.digest.held_rows`: the unchanged ones from the digest,
    the rest read) and one listing of each sample array's chunks, for every row."""
    held = held_rows(store)
    complete = set.intersection(*(store.stored_slots(name) for name in NAMES))  # every sample chunk there
    whole = np.isin(held.rows.slot, np.fromiter(complete, np.int64, len(complete)))
    missing = held.rows.take(~whole)
    damaged = {slot: (_row_problem(record) or UNREADABLE_META, _version(record))  # refused histograms too
               for slot, record in held.damaged.items()}
    damaged.update({slot: (MISSING_CHUNK, version) for slot, version in zip(missing.slot.tolist(),
                                                                             missing.version.tolist())})
    return held.rows.take(whole), damaged


def counts_of(damaged: dict[int, tuple[str, int]]) -> dict[str, int]:
    """Damaged slots per problem, the problems with none left out, in `PROBLEMS` order."""
    counts = {problem: 0 for problem in PROBLEMS}
    for problem, _ in damaged.values():
        counts[problem] += 1
    return {problem: n for problem, n in counts.items() if n}


def warning_line(url: str, damaged: dict[int, tuple[str, int]], used: int) -> str:
    """One line naming the damaged slots (the first few) and what to do about them."""
    named = ", ".join(f"slot {slot} {problem}" for slot, (problem, _) in sorted(damaged.items())[:_LISTED])
    more = f" and {len(damaged) - _LISTED} more" if len(damaged) > _LISTED else ""
    return (f"warning: buffer {url}: {len(damaged)} damaged slot{'' if len(damaged) == 1 else 's'} quarantined "
            f"({named}{more}); using the other {used} samples; `nsf buffer verify {url}` checks every slot, "
            f"`--repair` frees the damaged ones")


def _chunks_problem(store: Store, slot: int, record: dict) -> str | None:
    """The problem of `slot`'s sample chunks read back against `record`'s checksums, or None."""
    hashes = record.get(CHECKSUM_KEY) or {}
    worst = None
    for name in CHECKSUM_ORDER:
        chunks = store.chunks[name]
        (stored,) = chunks.raw.read_many([slot])
        if stored is None:
            return MISSING_CHUNK
        try:
            if isinstance(stored, BaseException):
                raise stored
            array = chunks.decode(stored)
        except Exception:  # noqa: BLE001 - an unreadable file, a short chunk, a Blosc error
            worst = TORN
            continue
        if name in hashes and hashes[name] != checksum(array):
            worst = worst or CHECKSUM_MISMATCH
    return worst


def verify(store: Store, repair: bool = False) -> dict:
    """Read every meta row and every chunk of every slot with a row. Returns {"slots": capacity,
    "counts": {"ok", "empty", and each of `PROBLEMS`: slots}, "damaged": {slot: problem},
    "repaired": slots whose row was cleared}. A slot whose chunks fail is judged again when its
    row changed meanwhile (a job's writer rewrote it), so a verify beside a running job reports
    no damage that is only a rewrite in progress. repair: clear the meta row of each damaged slot
    that still holds the row judged (a row rewritten meanwhile is left alone); run it while no
    job writes to the buffer."""
    counts = {"ok": 0, "empty": 0, **{problem: 0 for problem in PROBLEMS}}
    rows = store.read_meta_rows()
    damaged: dict[int, str] = {}
    for slot, record in enumerate(rows):
        if record is None:
            counts["empty"] += 1
            continue
        problem = _row_problem(record) or _chunks_problem(store, slot, record)
        if problem is not None and problem != UNREADABLE_META:
            again = store.read_rows([slot])[slot]   # a writer may have rewritten the slot since its row was read
            if again != record:
                record = again
                problem = None if again is None else _row_problem(again) or _chunks_problem(store, slot, again)
        if record is None:
            counts["empty"] += 1
        elif problem is None:
            counts["ok"] += 1
        else:
            counts[problem] += 1
            damaged[slot] = problem
    repaired = 0
    if repair:
        for slot in damaged:
            (stored,) = store.meta_chunks.raw.read_many([slot])
            again = store.decode_stored_row(stored)
            if again == rows[slot] or (isinstance(again, Exception) and str(again) == str(rows[slot])):
                store.write_meta(slot, None)
                repaired += 1
    return {"slots": store.capacity, "counts": counts, "damaged": damaged, "repaired": repaired}
