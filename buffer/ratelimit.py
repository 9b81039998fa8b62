"""`RateLimiter`: Reverb's sample-to-insert ratio limiter.

Let D = samples_per_insert * inserts - samples (sampled items, not batches). Before
`min_fill` slots are ready nothing is sampled and inserts are free. After that an insert is
allowed while D (counting leases in flight as inserts) stays <= spi * min_fill + margin, and a
batch of B while D - B >= spi * min_fill - margin; the side that runs ahead blocks. With
samples_per_insert = 0 only the minimum fill applies. The limiter keeps the counts (the
coordinator reports each commit with `on_insert` and each sampled batch with `on_sample`);
the coordinator waits on its condition variable and asks `can_insert` / `can_sample` again.
"""
from __future__ import annotations


class RateLimiter:
    """`inserted`: a reopened buffer's ready slots. They count as inserted and, beyond
    `min_fill`, as already sampled at the target ratio, so a resumed run stands where a fresh
    run stands once filled (D = spi * min_fill): counting them as never sampled would let the
    learner take spi * inserted items before the writers could insert again."""

    def __init__(self, min_fill: int, samples_per_insert: float, error_margin: float, inserted: int = 0) -> None:
        self.min_fill = min_fill
        self.spi = samples_per_insert
        self.margin = error_margin
        self.inserts = int(inserted)  # read-only outside: `on_insert` / `on_sample` count
        self.samples = int(samples_per_insert * max(0, self.inserts - min_fill))

    def on_insert(self) -> None:
        """Count one committed insert (its lease was allowed by `can_insert`)."""
        self.inserts += 1

    def on_sample(self, batch: int) -> None:
        """Count a sampled batch of `batch` items (allowed by `can_sample`)."""
        self.samples += int(batch)

    def _diff(self, pending: int = 0) -> float:
        return self.spi * (self.inserts + pending) - self.samples

    def can_insert(self, ready: int, pending: int) -> bool:
        """May one more lease start, with `pending` leases not yet committed?"""
        if self.spi == 0 or ready + pending < self.min_fill:
            return True
        return self._diff(pending + 1) <= self.spi * self.min_fill + self.margin

    def can_sample(self, ready: int, batch: int) -> bool:
        """May a batch of `batch` items be sampled, with `ready` slots ready?"""
        if ready < max(1, self.min_fill):
            return False
        if self.spi == 0:
            return True
        return self._diff() - batch >= self.spi * self.min_fill - self.margin

    def stall_free(self, batch: int) -> bool:
        """Whether the margin is wide enough that writers and a batch-`batch` reader cannot both block."""
        return self.spi == 0 or 2 * self.margin >= self.spi + batch
