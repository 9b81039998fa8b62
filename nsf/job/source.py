"""`BufferSource`: a buffer Reader as the Learner's data source, the one object between the
replay buffer and the learner (job runtimes, `nsf train`, the benchmarks; built by
nsf.job.parts.open_learner_source).

It lives in nsf/ because it is wiring: the Learner takes any object with ``next_batch(timeout)
-> batch`` and ``stats() -> dict`` (learner/ may not import buffer/), and the buffer need not
know what the learner logs. It hashes nothing: the Reader verifies each sample's checksums as
it reads it and counts what it verified and what was torn; `stats()` reports those counts.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from buffer import Reader

STARVED_POLL = 0.05   # seconds one batch attempt waits before `starved` is called (local mode: render one more)


class BufferSource:
    """Batches from `reader`; stats from its coordinator and its counts. `starved`: called (no
    arguments) whenever no batch came within STARVED_POLL s, until one comes or `timeout`
    passes (local mode renders and writes one more triplet: that time counts as the learner's
    data wait); None: next_batch waits on the reader for the whole timeout."""

    def __init__(self, reader: Reader, starved: Callable[[], object] | None = None) -> None:
        self.reader = reader
        self.starved = starved

    def next_batch(self, timeout: float | None = None) -> dict:
        """The next verified batch (buffer.Reader's); TimeoutError after `timeout` s without one."""
        if self.starved is None:
            return self.reader.next_batch(timeout=timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self.reader.next_batch(timeout=STARVED_POLL)
            except TimeoutError:
                if deadline is not None and time.monotonic() > deadline:
                    raise
                self.starved()

    def stats(self) -> dict:
        """The coordinator's stats() (without its "time"), the reader's counts as "reader"
        (batches, reads, dropped) and its verification as "verified_samples" and "torn_samples"."""
        stats = dict(self.reader.coordinator.stats())
        stats.pop("time", None)
        counts = dict(self.reader.counts)
        stats["verified_samples"] = counts.pop("verified")
        stats["torn_samples"] = counts.pop("torn")
        stats["reader"] = counts
        return stats

    def close(self) -> None:
        """Stop the reader's prefetching."""
        self.reader.close()
