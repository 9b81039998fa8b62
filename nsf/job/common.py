"""Pieces both runtimes share: stopping on Ctrl-C / SIGTERM, workers' seeds, progress lines
(steps and minutes against the budget that decides), the final summary."""
from __future__ import annotations

import contextlib
import signal
import threading
import time
import zlib
from pathlib import Path

from nsf.jobconfig import JobConfig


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


def worker_seed(seed: int, worker_id: str, restarts: int) -> int:
    """The seed of scene worker `worker_id` ("scene#index") started `restarts` times before, in a
    job of workers.seed `seed`: distinct per scene, index and restart, the same in every process
    (crc32 of the id, never Python's salted hash()); a non-negative int for numpy's default_rng."""
    return (seed % 2**32) << 64 | zlib.crc32(worker_id.encode()) << 32 | restarts % 2**32


def run_dir(config: JobConfig, workspace: str | Path) -> Path:
    return (Path(workspace) / "runs" / config.name).resolve()


def buffer_line(stats: dict) -> str:
    """The buffer's part of a progress line, from a buffer stats() dict (a job's or a store's on disk)."""
    shares = " ".join(f"{name}:{s['share']:.0%}" for name, s in sorted(stats["scenes"].items()))
    return (f"buffer {stats['ready']}/{stats['capacity']} [{shares}] ins {stats['insert_rate']:.1f}/s "
            f"spi {stats['samples_per_insert']:.2f}")


def time_decides(figures: dict) -> bool:
    """Whether the time budget (figures' "budget_seconds", None: none) ends the learner's
    training before its "target_steps" do, at its pace so far (steps per trained second; before
    the first step: whether there is a budget at all and no step target)."""
    budget, target = figures.get("budget_seconds"), figures.get("target_steps")
    if not budget:
        return False
    steps, trained = int(figures.get("steps") or 0), float(figures.get("trained_seconds") or 0.0)
    if not target:
        return True
    if trained >= budget:
        return steps < target
    return steps > 0 and trained * target / steps > budget


def progress(figures: dict) -> str:
    """The learner's steps and training minutes against the budget that decides (time_decides):
    "step 780, 9.4/12.0 min of the time budget" or "step 300/300, 1.2 min" ("1.2/12.0 min" when
    a time budget is set but the steps end first)."""
    steps, target = int(figures.get("steps") or 0), figures.get("target_steps", "?")
    minutes = float(figures.get("trained_seconds") or 0.0) / 60
    budget = figures.get("budget_seconds")
    if time_decides(figures):
        return f"step {steps}, {minutes:.1f}/{budget / 60:.1f} min of the time budget"
    return f"step {steps}/{target}, {minutes:.1f}" + (f"/{budget / 60:.1f}" if budget else "") + " min"


def status_line(stats: dict) -> str:
    """One progress line from JobHub.job_stats()."""
    lr = stats.get("learner") or {}
    loss = lr.get("loss_mean")
    learner = (progress(lr) + ";"
               + (f" loss {loss:.4f}" if loss is not None else "")
               + f" {lr.get('steps_per_s', 0.0):.2f} steps/s wait {lr.get('data_wait_fraction', 0.0):.0%}")
    buffer = buffer_line(stats)
    w = stats.get("workers") or {}
    pending = f", {w['pending']} pending" if w.get("pending") else ""
    workers = f"workers {w.get('alive', 0)}/{len(w.get('per_worker', {}))} alive{pending}, {w.get('restarts', 0)} restarts"
    return f"{learner} | {buffer} | {workers}"


class Ticker:
    """True once every `every` seconds (progress lines)."""

    def __init__(self, every: float) -> None:
        self.every = every
        self.next = time.monotonic() + every

    def due(self) -> bool:
        now = time.monotonic()
        if now >= self.next:
            self.next = now + self.every
            return True
        return False


def summary_line(summary: dict) -> str:
    """The job's last line: where it ended (progress), why (summary["reason"]), what it left."""
    how = "stopped" if summary["stopped"] else "finished"
    figures = dict(summary["learner"] or {}, steps=summary["steps"], target_steps=summary["target_steps"])
    return (f"nsf run: {how} at {progress(figures)}: {summary['reason']}; checkpoint "
            f"{summary['checkpoint'] or '(none yet)'}; buffer {summary['buffer']} "
            f"({summary['ready']} ready samples of {', '.join(summary['scenes']) or 'no scene'})")
