"""The job's progress lines: the learner's steps and minutes against the budget that decides,
the buffer's and the workers' figures, a ticker pacing the lines, and the final summary line."""
from __future__ import annotations

import time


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
    figures = stats.get("learner") or {}
    loss = figures.get("loss_mean")
    learner = (progress(figures) + ";"
               + (f" loss {loss:.4f}" if loss is not None else "")
               + f" {figures.get('steps_per_s', 0.0):.2f} steps/s wait {figures.get('data_wait_fraction', 0.0):.0%}")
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
