"""Samplers: choose which ready slots a batch reads. Each is `fn(index, n, rng) -> [slot]`.

Slots are drawn without replacement while the buffer holds enough ready slots, with
replacement otherwise. `rng` is a numpy Generator.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from buffer.index import Index

Sampler = Callable[[Index, int, np.random.Generator], list[int]]


def _draw(candidates: np.ndarray, n: int, rng: np.random.Generator, weights: np.ndarray | None = None) -> list[int]:
    """`n` of the slots in `candidates` (int [k], in slot order)."""
    p = None if weights is None else weights / weights.sum()
    picks = rng.choice(len(candidates), size=n, replace=n > len(candidates), p=p)
    return [int(candidates[int(i)]) for i in picks]


def uniform(index: Index, n: int, rng: np.random.Generator) -> list[int]:
    """Every ready slot equally likely."""
    return _draw(index.ready_array(), n, rng)


def scene_balanced(index: Index, n: int, rng: np.random.Generator) -> list[int]:
    """A scene uniformly at random for each item, then a slot of that scene uniformly."""
    scenes = sorted(index.scene_counts())
    per_scene = np.bincount(rng.integers(len(scenes), size=n), minlength=len(scenes))
    out: list[int] = []
    for name, k in zip(scenes, per_scene):
        if k:
            out += _draw(index.ready_of(name), int(k), rng)
    rng.shuffle(out)
    return out


def recency(half_life: float) -> Sampler:
    """Weight 2^(-age / half_life), age = number of inserts after the slot's own."""
    def sample(index: Index, n: int, rng: np.random.Generator) -> list[int]:
        ready = index.ready_array()
        ages = (index.next_order - 1 - index.orders(ready)).astype(np.float64)
        return _draw(ready, n, rng, np.exp2(-ages / half_life))
    return sample


def make_sampler(name: str, recency_half_life: float = 1000.0) -> Sampler:
    if name == "uniform":
        return uniform
    if name == "scene_balanced":
        return scene_balanced
    if name == "recency":
        return recency(recency_half_life)
    raise ValueError(f"unknown sampler {name!r} (uniform, scene_balanced, recency)")
