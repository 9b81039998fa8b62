"""The index and counters of a buffer rebuilt from its store: what a coordinator does on open,
and the stats of a store on disk without a job (`nsf stats PATH`, `nsf train --buffer`)."""
from __future__ import annotations

import gc
import sys
import time

import numpy as np

from buffer.index import READY, Index
from buffer.stats import Counters, summarize
from buffer.verify import UNREADABLE_META, counts_of, scan, warning_line

_WARNED: set[str] = set()  # the damage warnings this process printed


def rebuild(store, now: float | None = None) -> tuple[Index, Counters]:
    """Index and counters of a store from its meta rows and its last snapshot (no job needed).
    A damaged slot (`buffer.verify.scan`: a meta row that does not decode, a sample chunk gone)
    is quarantined: left free for writers, never sampled, listed in `quarantined` and counted
    in `corrupt_rows` (per problem in the counters' `damage`), with one warning line on stderr
    (once per process for the same damage);
    every other slot is used. A slot the snapshot lists as quarantined stays so while its row
    names the same version (the damaged sample is still there). `now`: when the counters start
    without a snapshot (None: time.time())."""
    index = Index(store.capacity)
    snapshot = store.read_snapshot()
    counters = Counters.from_snapshot(snapshot, now=now)
    quarantined = {int(slot): int(version) for slot, version in (snapshot or {}).get("quarantined") or []}
    collecting = gc.isenabled()
    gc.disable()  # millions of new containers: collections of the growing heap, not the work, took most of the time
    try:
        whole, damaged = scan(store)
        still = np.zeros(store.capacity, np.int64)  # version of each slot the snapshot quarantined (0: none)
        for slot, version in quarantined.items():
            if 0 <= slot < store.capacity:
                still[slot] = version
        kept = still[whole.slot] != whole.version
        index.quarantined.update(zip(whole.slot[~kept].tolist(), whole.version[~kept].tolist()))
        rows = whole.take(kept)
        refused = index.restore_rows(rows)  # histograms of other lengths than their scene's sums
        if refused:
            version_of = dict(zip(rows.slot.tolist(), rows.version.tolist()))
            damaged.update({slot: (UNREADABLE_META, version_of[slot]) for slot in refused})
        index.quarantined.update({slot: version for slot, (_, version) in damaged.items()})
        index.renumber()
    finally:
        if collecting:
            gc.enable()
    if snapshot:
        index.next_version = max(index.next_version, int(snapshot.get("next_version", 1)))
    counters.values["corrupt_rows"] = len(damaged)
    counters.damage = counts_of(damaged)
    line = warning_line(store.url, damaged, index.count(READY)) if damaged else None
    if line is not None and line not in _WARNED:  # once per process: `nsf stats --watch` rebuilds every interval
        _WARNED.add(line)
        print(line, file=sys.stderr, flush=True)
    return index, counters


def offline_stats(store) -> dict:
    """`stats()` of a store on disk, as of its last snapshot's counters and its current rows."""
    index, counters = rebuild(store)
    snapshot = store.read_snapshot() or {}
    now = float(snapshot.get("time", time.time()))
    return summarize(index, counters, store.describe(), float(snapshot.get("target_samples_per_insert", 0.0)), now)
