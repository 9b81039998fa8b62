"""The learner side of a job, shared by local and Ray mode: a batch source that re-checks every
sample's checksums, and a meter turning per-step figures into job figures.
"""
from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np

from buffer.store import ARRAYS, CHECKSUM_KEY, checksum

# batch key -> dtype the store keeps it in (the Reader hands ao out as float32; float16 -> float32
# -> float16 is exact, so the XXH3-64 of the stored bytes can be recomputed)
_STORED = {name: np.dtype(dtype) for name, (_, dtype) in ARRAYS.items()}


class CheckedSource:
    """Wraps a learner source (``next_batch``, ``stats``); with verify=True it recomputes the
    XXH3-64 checksums of every sample of every batch against those in its meta row and counts
    torn ones (a sample whose bytes are not those its writer committed). The counts appear in
    stats()."""

    def __init__(self, source, verify: bool) -> None:
        self.source = source
        self.verify = verify
        self.verified = 0
        self.torn = 0

    def next_batch(self, timeout: float | None = None) -> dict:
        batch = self.source.next_batch(timeout=timeout)
        if self.verify:
            for i, meta in enumerate(batch["meta"]):
                hashes = meta.get(CHECKSUM_KEY) or {}
                bad = any(hashes.get(name) != checksum(batch[name][i].cpu().numpy().astype(dtype))
                          for name, dtype in _STORED.items())
                self.torn += int(bad)
                self.verified += 1
        return batch

    def stats(self) -> dict:
        stats = self.source.stats()
        stats["verified_samples"] = self.verified
        stats["torn_samples"] = self.torn
        return stats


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

    def figures(self, learner, checkpoint: str | None, source: CheckedSource, state: str) -> dict:
        """The job's learner figures (plain values)."""
        return {"state": state, "steps": int(learner.steps_done), "target_steps": int(learner.config.steps),
                "loss": self.losses[-1] if self.losses else None,
                "loss_mean": float(np.mean(self.losses)) if self.losses else None,
                "loss_first_mean": float(np.mean(self.first_losses)) if self.first_losses else None,
                "steps_per_s": self.steps_per_s or (self.steps / self.step_s if self.step_s else 0.0),
                "data_wait_fraction": self.wait_s / self.step_s if self.step_s else 0.0,
                "skipped": int(learner.skipped), "checkpoint": checkpoint,
                "trained_seconds": float(learner.trained_seconds),
                "verified_samples": source.verified, "torn_samples": source.torn}


def latest_checkpoint(learner) -> str | None:
    path: Path | None = learner.latest_checkpoint()
    return str(path) if path is not None else None
