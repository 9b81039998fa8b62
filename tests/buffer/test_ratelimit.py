"""RateLimiter on its own, as Reverb tests its limiter: the counts at which inserts and samples
block and unblock, no threads, no clock."""
from __future__ import annotations

import random

from buffer.ratelimit import RateLimiter


def _insert(limiter: RateLimiter, ready: int) -> int:
    """One lease and its commit, if allowed; the ready slots after it."""
    assert limiter.can_insert(ready, 0)
    limiter.on_insert()
    return ready + 1


def test_min_size_to_sample():
    limiter = RateLimiter(min_fill=3, samples_per_insert=0.0, error_margin=0.0)
    for ready in range(3):
        assert not limiter.can_sample(ready, 1)  # below the minimum fill: nothing to sample
        assert limiter.can_insert(ready, 0)
        limiter.on_insert()
    assert limiter.can_sample(3, 1) and limiter.can_sample(3, 1000)  # no ratio: any batch, any count
    for _ in range(100):
        limiter.on_sample(8)
    assert limiter.can_sample(3, 8) and limiter.can_insert(3, 50)
    assert (limiter.inserts, limiter.samples) == (3, 800)


def test_min_fill_zero_still_needs_one_ready_slot():
    limiter = RateLimiter(min_fill=0, samples_per_insert=1.0, error_margin=4.0, inserted=0)
    assert not limiter.can_sample(0, 1)
    limiter.on_insert()
    assert limiter.can_sample(1, 1)


def test_inserts_are_free_until_min_fill_then_leases_in_flight_count():
    limiter = RateLimiter(min_fill=5, samples_per_insert=1.0, error_margin=0.0)
    ready = 0
    for _ in range(5):
        ready = _insert(limiter, ready)
    assert not limiter.can_insert(ready, 0)  # a sixth: 1 * 6 - 0 > 1 * 5 + 0
    limiter.on_sample(1)
    assert limiter.can_insert(ready, 0)  # 6 - 1 = 5
    assert not limiter.can_insert(ready, 1)  # with one lease in flight: 7 - 1 > 5
    partly = RateLimiter(min_fill=5, samples_per_insert=1.0, error_margin=0.0, inserted=3)
    assert partly.can_insert(3, 1)  # 3 ready + 1 in flight: still below min_fill, free
    assert not partly.can_insert(3, 2)  # 5 counted: the ratio applies, 1 * (3 + 2 + 1) > 5


def test_samples_per_insert_blocks_inserts_at_the_upper_edge():
    # spi 2, margin 6, min_fill 4: D = 2 * inserts - samples must stay <= 2 * 4 + 6 = 14 for an insert
    limiter = RateLimiter(min_fill=4, samples_per_insert=2.0, error_margin=6.0)
    ready = 0
    for _ in range(7):
        ready = _insert(limiter, ready)
    assert not limiter.can_insert(ready, 0)  # an eighth: D = 16
    limiter.on_sample(1)
    assert not limiter.can_insert(ready, 0)  # D = 15 after it
    limiter.on_sample(1)
    assert limiter.can_insert(ready, 0)  # D = 14 after it
    assert not limiter.can_insert(ready, 1)  # unless a lease is already in flight


def test_samples_per_insert_blocks_samples_at_the_lower_edge():
    # spi 2, margin 6, min_fill 4: a batch of B needs D - B >= 2 * 4 - 6 = 2
    limiter = RateLimiter(min_fill=4, samples_per_insert=2.0, error_margin=6.0, inserted=4)
    assert limiter.can_sample(4, 6) and not limiter.can_sample(4, 7)  # D = 8
    limiter.on_sample(6)
    assert not limiter.can_sample(4, 1)  # D = 2: one more would leave 1
    limiter.on_insert()
    assert limiter.can_sample(5, 2) and not limiter.can_sample(5, 3)  # D = 4
    assert not limiter.can_sample(3, 1)  # and never below min_fill ready slots


def test_a_reopened_buffer_resumes_at_the_target_ratio_and_the_counts_are_its_own():
    # 10 ready slots, min_fill 2, spi 1: counted as 10 inserts and 8 samples, D = 2 = spi * min_fill,
    # where a fresh run stands once filled: both sides may go on, neither runs ahead
    limiter = RateLimiter(min_fill=2, samples_per_insert=1.0, error_margin=2.0, inserted=10)
    assert (limiter.inserts, limiter.samples) == (10, 8)
    assert limiter.can_insert(10, 0) and limiter.can_insert(10, 1) and not limiter.can_insert(10, 2)
    assert limiter.can_sample(10, 2) and not limiter.can_sample(10, 3)
    limiter.on_sample(2)
    assert (limiter.inserts, limiter.samples) == (10, 10)
    # the release job's buffer (480 slots, spi 32, min_fill 12, margin 128) reopened full: had its
    # content counted as never sampled, the learner could take 32 * 480 items (7680 batches of
    # 2) of the old triplets while every writer stayed blocked
    full = RateLimiter(min_fill=12, samples_per_insert=32.0, error_margin=128.0, inserted=480)
    assert full.can_insert(480, 0)
    batches = 0
    while full.can_sample(480, 2):
        full.on_sample(2)
        batches += 1
    assert batches == 64  # the margin's 128 items without an insert, then the learner waits
    assert full.can_insert(480, 0)


def test_ratio_holds_within_the_error_buffer_and_nothing_stalls():
    """Random writers and readers: whatever runs ahead blocks, D never leaves
    [spi * min_fill - margin, spi * min_fill + margin] once min_fill is reached, and with a
    stall-free margin one side can always go on."""
    spi, margin, min_fill, batch = 1.5, 5.0, 6, 4
    limiter = RateLimiter(min_fill, spi, margin)
    assert limiter.stall_free(batch)
    rng = random.Random(0)
    ready, low, high = 0, spi * min_fill - margin, spi * min_fill + margin
    for _ in range(5000):
        can_insert, can_sample = limiter.can_insert(ready, 0), limiter.can_sample(ready, batch)
        assert can_insert or can_sample
        if can_insert and (not can_sample or rng.random() < 0.5):
            limiter.on_insert()
            ready += 1
        else:
            limiter.on_sample(batch)
        diff = spi * limiter.inserts - limiter.samples
        if ready >= min_fill:
            assert low <= diff <= high
    assert abs(limiter.samples / limiter.inserts - spi) < (margin + spi * min_fill) / limiter.inserts + 1e-9


def test_too_narrow_a_margin_can_stall():
    limiter = RateLimiter(min_fill=1, samples_per_insert=4.0, error_margin=2.0, inserted=1)
    assert not limiter.stall_free(8)  # 2 * 2 < 4 + 8
    assert not limiter.can_insert(1, 0) and not limiter.can_sample(1, 8)  # both sides blocked at once
    wide = RateLimiter(min_fill=1, samples_per_insert=4.0, error_margin=6.0, inserted=1)  # (4 + 8) / 2
    assert wide.stall_free(8) and wide.can_insert(1, 0)
    assert RateLimiter(1, 0.0, 0.0).stall_free(1000)  # no ratio: nothing to stall
