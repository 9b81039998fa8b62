"""Coordinator: eviction balance, leases, samplers and the rate limiter, on a real store."""
from __future__ import annotations

import random
import time
from collections import Counter

import numpy as np
import pytest

from buffer import BufferConfig, BufferError, Coordinator, Writer
from buffer.check import token_record
from buffer.index import FREE, READY, WRITING, Index, Rows
from buffer.sampling import uniform
from buffer.stats import Counters, summarize

H, W = 16, 24
SUMMARY = {"bytes": 10}


def _coordinator(url, clock=None, **kw):
    return Coordinator(BufferConfig(**{"url": url, "capacity": 12, "height": H, "width": W, "min_fill": 1,
                                       "seed": 0, **kw}), clock=clock)


def _insert(c, scene):
    slot, version = c.lease(scene, timeout=5)
    assert c.commit(slot, version, SUMMARY)
    return slot


def test_new_scene_gets_its_share(url):
    c = _coordinator(url)
    for i in range(12):
        _insert(c, "ab"[i % 2])
    assert c.stats()["scenes"]["a"]["count"] == 6
    for _ in range(6):  # only the new scene inserts: it takes from the most represented ones
        _insert(c, "c")
    assert {k: v["count"] for k, v in c.stats()["scenes"].items()} == {"a": 4, "b": 4, "c": 4}
    for _ in range(20):
        _insert(c, "c")
    counts = {k: v["count"] for k, v in c.stats()["scenes"].items()}
    assert all(abs(n - 4) <= 1 for n in counts.values()), counts
    for i in range(30):
        _insert(c, "abc"[i % 3])
    counts = {k: v["count"] for k, v in c.stats()["scenes"].items()}
    assert all(abs(n - 4) <= 1 for n in counts.values()), counts
    assert abs(sum(v["share"] for v in c.stats()["scenes"].values()) - 1) < 1e-9
    c.close()


def test_eviction_is_oldest_first_within_a_scene(url):
    c = _coordinator(url, capacity=4)
    first = [_insert(c, "a") for _ in range(4)]
    assert [_insert(c, "a") for _ in range(4)] == first  # slots reused in insert order
    assert c.stats()["uses_before_eviction"]["evicted"] == 4
    c.close()


def test_expired_lease_frees_the_slot(url, clock):
    c = _coordinator(url, clock, capacity=2, lease_seconds=0.2)
    _insert(c, "a")
    slot, version = c.lease("a")
    assert slot == 1
    clock.advance(0.19)
    assert c.index_table()[1][1] == "writing"  # not yet
    clock.advance(0.02)
    assert not c.commit(slot, version, SUMMARY)  # too late: the lease expired
    stats = c.stats()
    assert stats["expired_leases"] == 1 and stats["writing"] == 0 and stats["ready"] == 1
    assert c.lease("a")[0] == 1  # the freed slot is reused, the committed one kept
    c.close()


def test_expiry_takes_only_leases_past_their_deadline():
    index = Index(6)
    leases = [index.acquire("a", 0.0, seconds)[:2] for seconds in (5, 1, 3, 2)]  # slots 0-3
    assert [slot for slot, _ in leases] == [0, 1, 2, 3]
    assert index.commit(*leases[1], 0.5, {})  # ended leases never expire later
    assert index.abort(*leases[3])
    assert index.count(WRITING) == 2 and index.next_deadline() == 3.0
    assert index.expire(2.5) == []
    assert index.expire(4.0) == [2]
    assert index.count(WRITING) == 1 and index.next_deadline() == 5.0
    slot, version, _ = index.acquire("a", 4.0, 0.5)  # the expired slot again, a new version
    assert slot == 2 and version == 5
    assert index.expire(10.0) == [2, 0]  # earliest deadline first
    assert index.next_deadline() is None and index.count(WRITING) == 0
    assert [s.state for s in index.slots].count(READY) == 1 and index.slots[1].state == READY


def test_abort_and_lease_timeout(url, clock):
    c = _coordinator(url, clock, capacity=2, lease_seconds=60.0)
    a, b = c.lease("a"), c.lease("a")
    t0 = clock.now()
    assert c.lease("a", timeout=0.2) is None  # every slot is being written
    assert 0.2 <= clock.now() - t0 < 0.21  # it waited out its timeout, not a lease's deadline
    assert c.abort(*a) and not c.abort(*a)
    assert c.lease("a", timeout=0.2)[0] == a[0]
    assert c.stats()["blocked_seconds"]["insert"] == clock.now() - t0  # the wait, then none
    c.close()


def test_a_blocked_lease_gets_the_slot_of_a_lease_that_expires(url, clock):
    c = _coordinator(url, clock, capacity=2, lease_seconds=5.0)
    first = c.lease("a")
    clock.advance(1.0)
    c.lease("a")
    t0 = clock.now()
    slot, version = c.lease("a")  # no timeout: waits until the first lease's deadline
    assert slot == first[0] and version > first[1]
    assert 4.0 <= clock.now() - t0 < 4.01
    stats = c.stats()
    assert stats["expired_leases"] == 1 and stats["writing"] == 2
    c.close()


def test_sample_waits_for_min_fill(url, clock):
    c = _coordinator(url, clock, min_fill=3)
    _insert(c, "a"), _insert(c, "a")
    assert c.sample(2, timeout=0.1) == []
    assert c.stats()["blocked_seconds"]["sample"] >= 0.1
    _insert(c, "a")
    pairs = c.sample(2, timeout=1)
    assert len(pairs) == 2 and all(c.is_current(s, v) for s, v in pairs)
    c.close()


def test_scene_balanced_and_recency_samplers(url):
    balanced = _coordinator(url + "-b", sampler="scene_balanced")
    for i in range(12):
        _insert(balanced, "a" if i < 10 else "b")
    scenes = Counter(balanced.index.slots[s].scene for s, _ in balanced.sample(400, timeout=1))
    assert 150 < scenes["b"] < 250  # half the draws although b holds 2 of 12 slots
    balanced.close()
    recent = _coordinator(url + "-r", sampler="recency", recency_half_life=2.0)
    for i in range(12):
        _insert(recent, "a")
    orders = [recent.index.slots[s].order for s, _ in recent.sample(400, timeout=1)]
    assert sum(o >= 8 for o in orders) > 0.7 * len(orders)  # the 4 newest: 76% of the weight (uniform: 33%)
    recent.close()


def test_rate_limiter_holds_samples_per_insert(url, clock):
    """spi 2, margin 6, min_fill 4: inserts are free up to 4 ready, then allowed while
    2 * inserts - samples <= 2 * 4 + 6; a batch of 4 while 2 * inserts - samples - 4 >= 2 * 4 - 6."""
    c = _coordinator(url, clock, samples_per_insert=2.0, spi_error_margin=6.0, min_fill=4, capacity=40)
    inserted = 0
    while (pair := c.lease("a", timeout=0.0)) is not None:
        assert c.commit(*pair, SUMMARY)
        inserted += 1
    assert inserted == 7  # 2 * 7 = 14 = 8 + 6: an eighth would exceed the margin
    assert c.lease("a", timeout=1.0) is None  # blocked for its whole timeout
    batches = 0
    while c.sample(4, timeout=0.0):
        batches += 1
    assert batches == 3  # 14 - 4 * 3 - 4 = -2 < 2: a fourth batch would fall below
    assert c.sample(4, timeout=1.0) == []
    assert c.stats()["blocked_seconds"] == {"insert": pytest.approx(1.001), "sample": pytest.approx(1.001)}
    for _ in range(50):  # in step: one batch per two inserts, neither side blocked
        for _ in range(2):
            assert c.commit(*c.lease("a", timeout=0.0), SUMMARY)
        assert len(c.sample(4, timeout=0.0)) == 4
    stats = c.stats()
    assert (stats["inserts"], stats["samples"]) == (107, 212)
    assert c.limiter.inserts == 107 and c.limiter.samples == 212
    c.close()


def test_too_small_margin_is_an_error(url):
    c = _coordinator(url, samples_per_insert=4.0, spi_error_margin=2.0)
    with pytest.raises(BufferError, match="spi_error_margin"):
        c.sample(8, timeout=0.1)
    c.close()


def test_reopen_rebuilds_the_index_and_counters(url):
    c = _coordinator(url, capacity=5)
    writer = Writer(c.store, c)
    for i in range(8):
        writer.write(token_record(i + 1, "ab"[i % 2], H, W))
    c.sample(3, timeout=1)
    table = c.index_table()
    c.close()  # writes the counter snapshot
    again = _coordinator(url, capacity=5)
    assert again.index_table() == table
    stats = again.stats()
    assert stats["inserts"] == 8 and stats["samples"] == 3
    slot, version = again.lease("a")
    assert version > max(row[2] for row in table)  # versions never go back
    again.close()


class _RestartedBeforeCommit:
    """What a writer talks to when its coordinator dies between the lease and the commit: leases
    come from `old`, the commit goes to a coordinator of the same store opened only then."""

    def __init__(self, old, reopen) -> None:
        self.old, self.reopen, self.new = old, reopen, None

    def lease(self, scene, timeout=None):
        return self.old.lease(scene, timeout=timeout)

    def commit(self, slot, version, summary):
        self.new = self.reopen()
        return self.new.commit(slot, version, summary)

    def report_rejected(self, scene, count, reason):
        self.old.report_rejected(scene, count, reason)


def test_a_restarted_coordinator_takes_on_the_leases_of_the_one_before(url):
    from buffer.reader import read_valid
    old = _coordinator(url, capacity=4)
    for i in range(2):
        Writer(old.store, old).write(token_record(i + 1, "a", H, W))
    # restarted after the write, before the commit: the rebuilt index lists the complete sample
    route = _RestartedBeforeCommit(old, lambda: _coordinator(url, capacity=4))
    slot = Writer(old.store, route).write(token_record(3, "b", H, W))
    first = route.new
    ready = {s: v for s, state, v, _ in first.index_table() if state == READY}
    assert slot in ready and read_valid(first.store, slot, ready[slot]) is not None
    # restarted while the writer wrote (its meta row was cleared when the new index was built)
    slot, version = first.lease("b")
    again = _coordinator(url, capacity=4)
    record = token_record(4, "b", H, W)
    row = dict(record["meta"], slot=slot, version=version, inserted=time.time(), summary=SUMMARY)
    again.store.write_slot(slot, {k: v for k, v in record.items() if k != "meta"}, row, checksums=True)
    assert again.commit(slot, version, SUMMARY)
    assert [slot, READY, version, "b"] in again.index_table()
    assert read_valid(again.store, slot, version) is not None
    assert again.stats()["scenes"]["b"]["inserts"] >= 1
    assert again.lease("a")[1] > version          # versions stay unique
    # a lease whose slot the new coordinator gave to another writer meanwhile is refused
    slot, version = again.lease("b")
    again.store.write_meta(slot, None)             # the write's first step: the row cleared
    third = _coordinator(url, capacity=4)
    taken = third.lease("a")
    assert taken[0] == slot                         # the only free slot
    again.store.write_slot(slot, {k: v for k, v in record.items() if k != "meta"}, dict(row, version=version),
                           checksums=True)
    assert not third.commit(slot, version, SUMMARY)
    assert [slot, WRITING, taken[1], "a"] in third.index_table()
    for c in (old, first, again, third):
        c.close()


def _scan_victim(index, scene):
    """The eviction rule by a scan of every slot: the lowest free slot, else the oldest ready
    slot of the scene holding most slots (ready or being written; ties: `scene`, then the
    scene whose oldest sample is oldest)."""
    free = [i for i, s in enumerate(index.slots) if s.state == FREE]
    if free:
        return free[0]
    held = Counter(s.scene for s in index.slots if s.state in (READY, WRITING))
    oldest = {}
    for i, s in enumerate(index.slots):
        if s.state == READY and (s.scene not in oldest or s.order < index.slots[oldest[s.scene]].order):
            oldest[s.scene] = i
    if not oldest:
        return None
    return oldest[max(oldest, key=lambda n: (held[n], n == scene, -index.slots[oldest[n]].order))]


def test_index_bookkeeping_matches_a_scan_of_the_slots():
    """Random leases, commits, aborts, drops and expiries: the index's kept counts, ready lists,
    histogram sums and eviction choice equal the ones a scan of every slot gives."""
    r = random.Random(0)
    index, now = Index(23), 0.0
    for step in range(3000):
        now += r.random()
        op = r.random()
        if op < 0.45:
            scene = r.choice("abcde")
            assert index.victim(scene) == _scan_victim(index, scene), step
            index.acquire(scene, now, r.choice([1.0, 5.0, 50.0]))
        elif op < 0.8 and index.leased:
            slot = r.choice(sorted(index.leased))
            hist = {"disparity_hist": [r.randrange(4) for _ in range(64)], "ao_hist": [r.randrange(4) for _ in range(20)]}
            index.commit(slot, index.leased[slot], now, hist if r.random() < 0.8 else {})
        elif op < 0.85 and index.leased:
            slot = r.choice(sorted(index.leased))
            index.abort(slot, index.leased[slot])
        elif op < 0.9 and index.count(READY):
            slot = r.choice(index.ready())
            index.drop(slot, index.slots[slot].version)
        else:
            index.expire(now)
        ready = [i for i, s in enumerate(index.slots) if s.state == READY]
        assert index.ready() == ready and index.ready_array().tolist() == ready
        assert [index.count(state) for state in (FREE, WRITING, READY)] == \
            [sum(s.state == state for s in index.slots) for state in (FREE, WRITING, READY)]
        assert index.scene_counts((READY, WRITING)) == Counter(s.scene for s in index.slots if s.state != FREE)
        for scene in "abcde":
            assert index.ready_of(scene).tolist() == [i for i in ready if index.slots[i].scene == scene]
            mine = [i for i in ready if index.slots[i].scene == scene and index.slots[i].summary]
            sums = index.ready_hists(scene)
            want = [sum(np.asarray(index.slots[i].summary[k], np.int64) for i in mine) for k in ("disparity_hist", "ao_hist")]
            if sums is None:
                assert not mine
            else:
                assert all(np.array_equal(got, w + np.zeros_like(got)) for got, w in zip(sums, want))
        assert index.orders(index.ready_array()).tolist() == [index.slots[i].order for i in ready]


def _cpu_per_call(fn, calls: int) -> float:
    best = float("inf")
    for _ in range(3):  # the best of three rounds: other processes share these CPUs
        t0 = time.process_time()
        for i in range(calls):
            fn(i)
        best = min(best, (time.process_time() - t0) / calls)
    return best


def test_lease_sample_and_stats_cost_hardly_grows_with_capacity():
    """On a full buffer, a lease + commit, a sample of 8 and stats() cost about the same with
    40,000 slots as with 400 (a scan of every slot made them ~100x dearer)."""
    costs = []
    for capacity in (400, 40_000):
        index = Index(capacity)
        hist = {"disparity_hist": [1] * 64, "ao_hist": [1] * 20}
        rows, _ = Rows.of_records({slot: {"version": slot + 1, "scene": f"s{slot % 30}", "inserted": float(slot),
                                          "summary": hist} for slot in range(capacity)})  # full, 30 scenes
        index.restore_rows(rows)
        index.renumber()
        rng, counters = np.random.default_rng(0), Counters()

        def lease_commit(i):
            slot, version, _ = index.acquire(f"s{i % 30}", 0.0, 60.0)
            index.commit(slot, version, 1.0, hist)

        info = {"capacity": capacity}
        costs.append([_cpu_per_call(lease_commit, 300), _cpu_per_call(lambda i: uniform(index, 8, rng), 100),
                      _cpu_per_call(lambda i: summarize(index, counters, info, 0.0, 1.0), 5)])
    small, large = costs
    assert large[0] < 5 * small[0] + 20e-6, costs
    assert large[1] < 10 * small[1] + 50e-6, costs
    assert large[2] < 5 * small[2] + 1e-3, costs
