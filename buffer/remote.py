"""The buffer coordinator's remote API: what writers, readers and the learner's source call.

One typing Protocol, implemented by `buffer.Coordinator` itself, by
`buffer.service.CoordinatorClient` (the coordinator over a local socket) and by the job's Ray
hub actor and its proxy (nsf/job/cluster/actors.py), each with explicit methods; tests/nsf/test_remote_api.py
checks that every one of them has every method with the Protocol's parameters. Values in and
out are plain (ints, floats, strings, lists, dicts), so they cross a socket as msgpack and Ray
as plain objects. Slots are indices into the store; versions are the coordinator's (unique per
slot across coordinator restarts: `buffer.coordinator` generations); timeouts are seconds, None
waits without limit.
"""
from __future__ import annotations

from typing import Protocol


class CoordinatorAPI(Protocol):
    def lease(self, scene: str, timeout: float | None = None) -> list[int] | None:
        """A [slot, version] to write a sample of `scene` into, or None after `timeout`."""

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        """Publish a written slot; False when its lease had expired (the sample is lost)."""

    def abort(self, slot: int, version: int) -> bool:
        """Give a leased slot back unwritten."""

    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        """`batch_size` [slot, version] pairs of ready slots ([] after `timeout`)."""

    def report_reads(self, failed: list[list[int]]) -> None:
        """[slot, version] pairs a reader found failing validation (current ones quarantined)."""

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        """Count `count` records of `scene` refused for `reason` before they were written."""

    def is_current(self, slot: int, version: int) -> bool:
        """Whether `slot` still holds `version`, ready."""

    def stats(self) -> dict:
        """The buffer's statistics (the shape `nsf stats --json` prints)."""

    def index_table(self) -> list[list]:
        """[[slot, state, version, scene]] per slot."""


# the Protocol's methods, what `buffer.service` serves (tests/nsf/test_remote_api.py checks they agree)
METHODS = ("lease", "commit", "abort", "sample", "report_reads", "report_rejected", "is_current", "stats",
           "index_table")
