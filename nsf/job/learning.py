"""The learner side of a job, shared by local and Ray mode: a meter turning per-step figures
into the job's learner figures.
"""
from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np

from nsf.job.source import BufferSource


class LearnerMeter:
    """Accumulates Learner.step() figures -> steps/s, data-wait fraction and loss over a window."""

    def __init__(self, window: int = 20) -> None:
        self.losses: deque[float] = deque(maxlen=window)
        self.first_losses: list[float] = []
        self.step_s = 0.0
        self.wait_s = 0.0
        self.steps = 0
        self.window_start = time.perf_counter()
        self.window_steps = 0
        self.steps_per_s = 0.0

    def add(self, figures: dict) -> None:
        self.steps += 1
        self.step_s += figures["step_s"]
        self.wait_s += figures["data_wait_s"]
        self.losses.append(float(figures["loss"]))
        if len(self.first_losses) < self.losses.maxlen:
            self.first_losses.append(float(figures["loss"]))
        self.window_steps += 1
        now = time.perf_counter()
        if now - self.window_start >= 2.0:
            self.steps_per_s = self.window_steps / (now - self.window_start)
            self.window_start, self.window_steps = now, 0

    def figures(self, learner, checkpoint: str | None, source: BufferSource, state: str) -> dict:
        """The job's learner figures (plain values); verified / torn samples: the counts of the
        source's Reader."""
        counts = source.reader.counts
        return {"state": state, "steps": int(learner.steps_done), "target_steps": int(learner.config.steps),
                "loss": self.losses[-1] if self.losses else None,
                "loss_mean": float(np.mean(self.losses)) if self.losses else None,
                "loss_first_mean": float(np.mean(self.first_losses)) if self.first_losses else None,
                "steps_per_s": self.steps_per_s or (self.steps / self.step_s if self.step_s else 0.0),
                "data_wait_fraction": self.wait_s / self.step_s if self.step_s else 0.0,
                "skipped": int(learner.skipped), "checkpoint": checkpoint,
                "trained_seconds": float(learner.trained_seconds),
                "verified_samples": counts["verified"], "torn_samples": counts["torn"]}


def latest_checkpoint(learner) -> str | None:
    path: Path | None = learner.latest_checkpoint()
    return str(path) if path is not None else None
