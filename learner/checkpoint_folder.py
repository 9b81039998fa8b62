"""A run's checkpoint folder: ``step_NNNNNNN.pt`` files (the zero-padded step, so names sort by
step), and which of them is the newest one that still loads.

A checkpoint counts as intact when ``torch.load(weights_only=True)`` reads it and it holds a
state_dict and info (a file cut short by a full disk or a killed copy does not load).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import torch

CHECKPOINT_GLOB = "step_*.pt"


def checkpoint_name(step: int) -> str:
    return f"step_{step:07d}.pt"


def checkpoint_label(path: str | Path) -> str:
    """How tables name a checkpoint: ``RUN step N`` for a run's ``RUN/checkpoints/step_NNNNNNN.pt``
    (the run name is what a user typed and recognises, the file name is the same in every run),
    else the file's stem (a shipped model's name, a file of the user's)."""
    path = Path(path)
    if path.parent.name == "checkpoints" and path.match(CHECKPOINT_GLOB) and path.stem[5:].isdigit():
        return f"{path.parent.parent.name} step {int(path.stem[5:])}"
    return path.stem


def checkpoint_files(folder: str | Path) -> list[Path]:
    """The checkpoints in `folder`, oldest step first ([] when the folder is missing)."""
    return sorted(Path(folder).glob(CHECKPOINT_GLOB))


class Intact(NamedTuple):
    """The newest checkpoint that loads (None: none does), its payload (loaded on the CPU), and
    the newer checkpoints that do not load, newest first."""
    path: Path | None
    payload: dict | None
    damaged: list[Path]


def intact_payload(path: str | Path) -> dict | None:
    """The checkpoint file's payload (loaded on the CPU) when it is intact, else None."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - any unreadable file is a damaged checkpoint
        return None
    return payload if isinstance(payload, dict) and "state_dict" in payload and "info" in payload else None


def newest_intact_checkpoint(folder: str | Path) -> Intact:
    """Try the checkpoints of `folder` newest first; stop at the first one that loads."""
    damaged: list[Path] = []
    for path in reversed(checkpoint_files(folder)):
        payload = intact_payload(path)
        if payload is not None:
            return Intact(path, payload, damaged)
        damaged.append(path)
    return Intact(None, None, damaged)
