"""Every RNG state a training run draws from (torch, CUDA, NumPy, Python, the augmenter's
generator) as plain values: tensors, numbers, strings and lists, so a checkpoint holding them
loads with ``torch.load(weights_only=True)`` and a resume draws what the uninterrupted run would."""
from __future__ import annotations

import random

import numpy as np
import torch

from learner.augment import TripletAugmenter


def rng_state(augmenter: TripletAugmenter) -> dict:
    """The current states: {"torch", "augment", "numpy", "python"} and "cuda" when CUDA is there."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, py_state, gauss_next = random.getstate()
    state = {"torch": torch.get_rng_state(), "augment": augmenter.get_state(),
             "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                       "has_gauss": int(has_gauss), "cached": float(cached)},
             "python": {"version": version, "state": list(py_state), "gauss_next": gauss_next}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict, augmenter: TripletAugmenter) -> None:
    """Restore what ``rng_state`` returned (CUDA's only where CUDA is there)."""
    torch.set_rng_state(state["torch"])
    augmenter.set_state(state["augment"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
