"""Pieces both runtimes share: stopping on Ctrl-C / SIGTERM, workers' seeds, progress lines, the
final summary."""
from __future__ import annotations

import contextlib
import signal
import threading
import time
import zlib
from pathlib import Path

from nsf.jobconfig import JobConfig


@contextlib.contextmanager
def stop_on_signals():
    """Yields an Event set by SIGINT or SIGTERM (instead of raising), so the job can checkpoint
    and flush before it exits; the previous handlers come back afterwards. Outside the main
    thread no handler can be installed and the Event is only set by the caller."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame):  # noqa: ARG001 - signal handler signature
        stop.set()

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


def status_line(stats: dict) -> str:
    """One progress line from JobHub.job_stats()."""
    lr = stats.get("learner") or {}
    loss = lr.get("loss_mean")
    learner = (f"step {lr.get('steps', 0)}/{lr.get('target_steps', '?')}"
               + (f" loss {loss:.4f}" if loss is not None else "")
               + f" {lr.get('steps_per_s', 0.0):.2f} steps/s wait {lr.get('data_wait_fraction', 0.0):.0%}")
    shares = " ".join(f"{name}:{s['share']:.0%}" for name, s in sorted(stats["scenes"].items()))
    buffer = (f"buffer {stats['ready']}/{stats['capacity']} [{shares}] ins {stats['insert_rate']:.1f}/s "
              f"spi {stats['samples_per_insert']:.2f}")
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
    how = "stopped" if summary["stopped"] else "finished"
    return (f"nsf run: {how} at step {summary['steps']}/{summary['target_steps']}; checkpoint "
            f"{summary['checkpoint'] or '(none yet)'}; buffer {summary['buffer']} "
            f"({summary['ready']} ready samples of {', '.join(summary['scenes']) or 'no scene'})")
