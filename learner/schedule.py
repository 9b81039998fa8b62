"""The learner's one lr schedule: a one-cycle (linear warm-up, then linear anneal) as a closed-form
function of the run's progress.

Progress is the larger of steps_done / steps and, under a time budget, trained_seconds /
budget_seconds: whichever of the two budgets ends the run first ends the cycle. Both numbers are
in a checkpoint, so a resumed run continues the lr sequence of the uninterrupted one, and a run
resumed with more steps or seconds stretches its cycle from where it is.
"""
from __future__ import annotations

ONE_CYCLE_DIV = 25.0       # the one-cycle starts at max lr / this
ONE_CYCLE_FINAL_DIV = 1e4  # and ends at its start lr / this (never 0)


def one_cycle_lr(progress: float, max_lr: float, pct_start: float) -> float:
    """The one-cycle lr at `progress` (fraction of the run, clamped to [0, 1]): linear warm-up from
    max_lr / ONE_CYCLE_DIV to max_lr over the first pct_start, then linear anneal to
    max_lr / ONE_CYCLE_DIV / ONE_CYCLE_FINAL_DIV at 1 (torch's OneCycleLR linear shape, by progress)."""
    progress = min(max(progress, 0.0), 1.0)
    start = max_lr / ONE_CYCLE_DIV
    if progress <= pct_start:
        return start + (max_lr - start) * progress / pct_start
    end = start / ONE_CYCLE_FINAL_DIV
    return max_lr + (end - max_lr) * (progress - pct_start) / (1.0 - pct_start)


def run_progress(steps_done: int, steps: int, trained_seconds: float, budget_seconds: float | None) -> float:
    """The fraction of the run done: steps_done / steps, or trained_seconds / budget_seconds when a
    budget (seconds of training) is set and further along."""
    progress = steps_done / steps
    if budget_seconds:
        progress = max(progress, trained_seconds / budget_seconds)
    return progress
