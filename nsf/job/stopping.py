"""Stopping a long task cleanly: a `Stop` event that says why, set by Ctrl-C / SIGTERM
(`stop_on_signals`) so the job (or a fit) can checkpoint and flush before it exits."""
from __future__ import annotations

import contextlib
import signal
import threading


class Stop(threading.Event):
    """An Event that also says why it was first set (`reason`, a phrase: "interrupted by Ctrl-C",
    "every scene worker failed (...)")."""

    def __init__(self) -> None:
        super().__init__()
        self.reason: str | None = None

    def stop(self, reason: str) -> None:
        if not self.is_set():
            self.reason = reason
        self.set()


@contextlib.contextmanager
def stop_on_signals():
    """Yields a Stop set by SIGINT (Ctrl-C) or SIGTERM (instead of raising), so the job can
    checkpoint and flush before it exits; the previous handlers come back afterwards. Outside the
    main thread no handler can be installed and the Stop is only set by the caller."""
    stop = Stop()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame):  # noqa: ARG001 - signal handler signature
        stop.stop(f"interrupted by {'Ctrl-C' if signum == signal.SIGINT else signal.Signals(signum).name}")

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
