"""The job driver, one for both runtimes: open the learner, train until it reaches its steps,
runtime.max_seconds of training have passed (the learner's trained_seconds: wall time of its
steps, from once the buffer holds min_fill, in this run and the runs it resumes, so a job
trained in pieces keeps one budget, the one its lr schedule spans) or SIGINT/SIGTERM arrives; report the learner's figures
to the hub after every round and print a status line every runtime.status_every seconds; end
with a checkpoint, the final figures (state "stopped" or "finished", and the reason) and the
summary. Progress lines show the steps and minutes against the budget that decides
(nsf.job.progress.progress).

A runtime places and calls the job's parts (`nsf.job.local.LocalRuntime`: one process;
`nsf.job.cluster.runtime.RayRuntime`: Ray actors); see `Runtime`.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Protocol

from nsf.job.progress import Ticker, status_line
from nsf.job.stopping import stop_on_signals
from nsf.jobconfig import JobConfig


def run_dir(config: JobConfig, workspace: str | Path) -> Path:
    """The job's run folder on this machine: WORKSPACE/runs/NAME (checkpoints, metrics.csv, tb/,
    lock.json; unused with runtime.storage), absolute."""
    return (Path(workspace) / "runs" / config.name).resolve()


def run_location(config: JobConfig, workspace: str | Path) -> str:
    """Where the job's run lives: STORAGE/runs/NAME with runtime.storage (an object store the
    learner's machine mirrors: nsf/job/run_folder.py), else run_dir's path."""
    storage = config.runtime.storage
    return f"{storage.rstrip('/')}/runs/{config.name}" if storage else str(run_dir(config, workspace))


class Runtime(Protocol):
    """Learner figures are `nsf.job.learning.LearnerMeter.figures` (plain values, "steps" the
    learner's steps done)."""

    def open(self) -> dict:
        """Start the workers and the learner -> the learner's first figures."""

    def wait_for_data(self, stop) -> None:
        """Return once the buffer holds min_fill samples (local: rendering them) or the
        nsf.job.stopping.Stop `stop` is set (a runtime may set it, with the reason, when no data
        can come): that wait is not training time."""

    def train(self) -> dict:
        """Train one round (local: render runtime.render_per_step triplets, then one step; Ray: a
        chunk of seconds) -> the learner's figures."""

    def checkpoint(self) -> str:
        """The checkpoint of the learner's current step, written unless it exists -> its path."""

    def report(self, figures: dict, wait: bool = False) -> None:
        """The learner's figures to the hub (wait: return once the hub has them)."""

    def job_stats(self) -> dict:
        """JobHub.job_stats() of the running job."""

    def close(self) -> dict:
        """Stop the workers and the learner, close the hub (the buffer's last snapshot) -> the
        last job_stats()."""


def drive(config: JobConfig, workspace: str | Path, runtime: Runtime, began: float) -> dict:
    """Run the job on `runtime`; began: time.monotonic() the job's seconds count from -> summary
    {steps, target_steps, checkpoint, buffer, ready, scenes, stopped, reason (why it ended, one
    phrase: learner.steps reached, the time budget spent, Ctrl-C / SIGTERM, or what a runtime
    stopped it for), run_dir, learner (the final figures, with "budget_seconds": runtime.max_seconds
    or None, and "reason"), workers, inserts, seconds, first_step_seconds (from began to the first
    step trained; None when none was)}."""
    rt = config.runtime
    budget = rt.max_seconds or None
    reason = None
    first_step = None
    try:
        with stop_on_signals() as stop:
            figures = dict(runtime.open(), budget_seconds=budget)
            runtime.wait_for_data(stop)
            opened_at = figures["steps"]
            ticker = Ticker(rt.status_every)
            while figures["steps"] < config.learner.steps:
                if stop.is_set():
                    reason = stop.reason or "stop requested"
                    break
                if budget and figures["trained_seconds"] >= budget:
                    reason = _spent(budget, figures["steps"] == opened_at)
                    break
                figures = dict(runtime.train(), budget_seconds=budget)
                if first_step is None and figures["steps"] > opened_at:
                    first_step = time.monotonic() - began
                runtime.report(figures)
                if ticker.due():
                    print(f"nsf run: {status_line(runtime.job_stats())}", flush=True)
            stopped = reason is not None
            reason = reason or f"learner.steps {config.learner.steps} reached"
            figures = dict(figures, checkpoint=runtime.checkpoint(), state="stopped" if stopped else "finished",
                           reason=reason)
            runtime.report(figures, wait=True)
    finally:
        stats = runtime.close()
    return {"steps": figures["steps"], "target_steps": config.learner.steps, "checkpoint": figures["checkpoint"],
            "buffer": config.buffer.url, "ready": stats["ready"], "scenes": sorted(stats["scenes"]),
            "stopped": stopped, "reason": reason, "run_dir": run_location(config, workspace),
            "learner": stats["learner"], "workers": stats["workers"], "inserts": stats["inserts"],
            "seconds": time.monotonic() - began, "first_step_seconds": first_step}


def _spent(budget: float, before_any_step: bool) -> str:
    """Why a job stopped at its time budget; before_any_step: it was spent before this run."""
    if before_any_step:
        return (f"the time budget (runtime.max_seconds {budget:g} s of training) was spent before this run: "
                f"raise runtime.max_seconds to train on")
    return f"the time budget (runtime.max_seconds {budget:g} s of training) is spent"
