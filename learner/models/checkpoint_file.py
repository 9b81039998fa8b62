"""Model checkpoints: plain dicts of tensors and primitives, read with ``torch.load(weights_only=True)``.

Layout: ``{"format": FORMAT, "arch": "raft-stereo" | "psmnet" | "cfnet", "preset": str | None, "model_config": dict,
"state_dict": {...}, "info": dict}``; ``model_config`` is authoritative (``preset`` is the name in
MODEL_CONFIGS the model was built from, ``model.config_name``: a label; the key keeps the
format's name). ``info`` is the caller's (step, metrics, optimizer state...), and must itself be
plain (tensors, numbers, strings, lists, dicts) to load back.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path

import torch
from torch import nn

from common.config import ConfigError, from_dict, to_dict
from learner.errors import LearnerError
from learner.models.named_configs import ARCHS

FORMAT = "nsf-stereo-checkpoint/1"


def save_checkpoint(path: str | Path, model: nn.Module, info: dict | None = None) -> Path:
    """Write ``model`` (and ``info``) to ``path`` atomically: a temp file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "arch": model.arch,
        "preset": model.config_name,
        "model_config": to_dict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "info": dict(info or {}),
    }
    # Created as open() creates files, mode 0o666 less the user's umask (mkstemp's are 0600: a
    # checkpoint others on a shared machine could not read); the random part keeps writers apart.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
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


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """-> (model on ``device`` in eval mode, info). Errors name the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise LearnerError(f"checkpoint {path} does not exist: pass a .pt file written by nsf train")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise LearnerError(f"checkpoint {path} is damaged or not a PyTorch checkpoint file: "
                           f"use a checkpoint written by nsf train") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or payload.get("arch") not in ARCHS:
        found = (payload.get("format"), payload.get("arch")) if isinstance(payload, dict) else type(payload).__name__
        raise LearnerError(f"checkpoint {path} is not an NS-Factory stereo checkpoint (found {found!r}, expected "
                           f"format {FORMAT!r}, arch one of {sorted(ARCHS)}): use a checkpoint written by nsf train")
    model_cls, config_cls = ARCHS[payload["arch"]]
    try:
        config = from_dict(config_cls, payload["model_config"], source="model_config", stored=True)
    except (KeyError, ConfigError) as e:
        raise LearnerError(f"checkpoint {path} has an unusable model_config ({e}): "
                           f"the file is damaged or was edited") from e
    model = model_cls(config, config_name=payload.get("preset"))
    _load_state(model, payload.get("state_dict", {}), path)
    return model.to(device).eval(), payload.get("info", {})


def checkpoint_info(path: str | Path) -> dict:
    """The ``info`` of the checkpoint at ``path`` (load_checkpoint's checks and errors)."""
    return load_checkpoint(path)[1]


def weights_only(checkpoint: str | Path, path: str | Path, info: dict | None = None) -> Path:
    """The network of ``checkpoint`` alone (no optimizer, scheduler or rng state) at ``path``: the
    file `--model` reads and the form a shipped model takes. Its info keeps the source's step,
    trained_seconds, loss settings and label histogram (learner.autoscale), plus ``source`` and
    ``info``."""
    model, source = load_checkpoint(checkpoint)
    train = source.get("train_config") or {}
    kept = {"step": source.get("step"), "trained_seconds": source.get("trained_seconds"),
            "loss_row": train.get("loss_row"), "label_histogram": source.get("label_histogram"),
            "source": str(checkpoint)}
    return save_checkpoint(path, model, {**{k: v for k, v in kept.items() if v is not None}, **(info or {})})


def _load_state(model: nn.Module, state: dict, path: Path) -> None:
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise LearnerError(f"checkpoint {path} does not match its own model config "
                           f"({str(e).splitlines()[0]}): the file is damaged or was edited") from e
