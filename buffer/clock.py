"""`Clock`: how the coordinator reads the time and waits for it to pass.

The coordinator's lease deadlines, timeouts, blocked seconds, sample ages and counter
history all come from one clock, so a test can pass one whose time moves only when the test
moves it (a wait then advances it) instead of sleeping. `WallClock` is the default: unix
seconds, and waits that take real time.
"""
from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """The time in seconds (unix seconds for `WallClock`)."""

    def wait(self, cond: threading.Condition, seconds: float | None) -> None:
        """Wait on `cond` (held by the caller) until notified or `seconds` have passed (None:
        no limit); like `Condition.wait`, it may return early."""


class WallClock:
    """`time.time()` and `Condition.wait`."""

    def now(self) -> float:
        return time.time()

    def wait(self, cond: threading.Condition, seconds: float | None) -> None:
        cond.wait(seconds)
