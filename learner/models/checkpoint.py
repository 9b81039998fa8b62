"""Model checkpoints: plain dicts of tensors and primitives, read with ``torch.load(weights_only=True)``.

Layout: ``{"format": FORMAT, "preset": str | None, "model_config": dict, "state_dict": {...},
"info": dict}``. ``info`` is the caller's (step, metrics, optimizer state...), and must itself be
plain (tensors, numbers, strings, lists, dicts) to load back.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch
from torch import nn

from learner.errors import LearnerError
from learner.models.raft_stereo import RAFTStereo, RAFTStereoConfig

FORMAT = "nsf-raft-stereo/1"


def save_checkpoint(path: str | Path, model: RAFTStereo, info: dict | None = None) -> Path:
    """Write ``model`` (and ``info``) to ``path`` atomically: a temp file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "preset": model.preset,
        "model_config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "info": dict(info or {}),
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[RAFTStereo, dict]:
    """-> (model on ``device`` in eval mode, info). Errors name the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise LearnerError(f"checkpoint {path} does not exist: pass a .pt file written by nsf train")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise LearnerError(f"checkpoint {path} is corrupt or not a torch file ({type(e).__name__}): "
                           f"use a checkpoint written by nsf train") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise LearnerError(f"checkpoint {path} is not an NS-Factory RAFT-Stereo checkpoint (format {found!r}, "
                           f"expected {FORMAT!r}): use a checkpoint written by nsf train")
    model = RAFTStereo(RAFTStereoConfig.from_dict(payload["model_config"]), preset=payload.get("preset"))
    _load_state(model, payload["state_dict"], path)
    return model.to(device).eval(), payload.get("info", {})


def _load_state(model: nn.Module, state: dict, path: Path) -> None:
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise LearnerError(f"checkpoint {path} does not match its own model config "
                           f"({str(e).splitlines()[0]}): the file is damaged or was edited") from e
