"""Coordinator: eviction balance, leases, samplers and the rate limiter, on a real store."""
from __future__ import annotations

import threading
import time
from collections import Counter

import pytest

from buffer import BufferConfig, BufferError, Coordinator, Writer
from buffer.check import token_record
from buffer.index import READY, WRITING, Index

H, W = 16, 24
SUMMARY = {"bytes": 10}


def _coordinator(url, **kw):
    return Coordinator(BufferConfig(**{"url": url, "capacity": 12, "height": H, "width": W, "min_fill": 1,
                                       "seed": 0, **kw}))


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


def test_expired_lease_frees_the_slot(url):
    c = _coordinator(url, capacity=2, lease_seconds=0.2)
    _insert(c, "a")
    slot, version = c.lease("a")
    assert slot == 1
    time.sleep(0.3)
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


def test_abort_and_lease_timeout(url):
    c = _coordinator(url, capacity=2)
    a, b = c.lease("a"), c.lease("a")
    t0 = time.time()
    assert c.lease("a", timeout=0.2) is None  # every slot is being written
    assert time.time() - t0 >= 0.2
    assert c.abort(*a) and not c.abort(*a)
    assert c.lease("a", timeout=0.2)[0] == a[0]
    assert c.stats()["blocked_seconds"]["insert"] >= 0.2
    c.close()


def test_sample_waits_for_min_fill(url):
    c = _coordinator(url, min_fill=3)
    _insert(c, "a"), _insert(c, "a")
    assert c.sample(2, timeout=0.1) == []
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


def test_rate_limiter_holds_samples_per_insert(url):
    spi, margin, min_fill, batch = 2.0, 6.0, 4, 4
    c = _coordinator(url, samples_per_insert=spi, spi_error_margin=margin, min_fill=min_fill)
    stop = threading.Event()
    worst = [0.0]

    def write():
        while not stop.is_set():
            pair = c.lease("a", timeout=0.1)
            if pair:
                c.commit(*pair, SUMMARY)

    def read():
        while not stop.is_set():
            c.sample(batch, timeout=0.1)
            with c.cond:
                if c.limiter.inserts >= min_fill:
                    drift = spi * (c.limiter.inserts - min_fill) - c.limiter.samples
                    worst[0] = max(worst[0], abs(drift))

    threads = [threading.Thread(target=write), threading.Thread(target=write), threading.Thread(target=read)]
    for t in threads:
        t.start()
    time.sleep(1.5)
    stop.set()
    for t in threads:
        t.join()
    stats = c.stats()
    assert stats["inserts"] > 20 and stats["samples"] > 40
    assert worst[0] <= margin + 1e-9, worst
    assert abs(stats["samples_per_insert"] - spi) <= (margin + spi * min_fill) / stats["inserts"] + 1e-9
    assert stats["blocked_seconds"]["insert"] > 0  # the writers ran ahead and were held back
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
