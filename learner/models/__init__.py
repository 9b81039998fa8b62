"""Stereo networks: ``build_model(name)``, checkpoints, the named model configs and their description.

``model(left, right, iters=N)``: images [B,3,H,W] float 0..255 -> list of [B,1,H,W]
full-resolution POSITIVE disparities (right pixel of x at x - d), the last the final one.
RAFT-Stereo returns one per iteration; PSMNet and CFNet (which ignore ``iters``) their three
hourglass (PSMNet) or stage (CFNet: 1/8, 1/4, 1/2) outputs in training mode and the final one in
eval mode.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from common.config import from_dict, to_dict
from learner.errors import LearnerError
from learner.models.cfnet import CFNet, CFNetConfig
from learner.models.checkpoint_file import checkpoint_info, load_checkpoint, save_checkpoint, weights_only
from learner.models.named_configs import ARCHS, MODEL_CONFIGS, arch_of
from learner.models.psmnet import PSMNet, PSMNetConfig
from learner.models.raft_stereo import RAFTStereo, RAFTStereoConfig

__all__ = ["ARCHS", "CFNet", "CFNetConfig", "MODEL_CONFIGS", "PSMNet", "PSMNetConfig", "RAFTStereo", "RAFTStereoConfig",
           "build_model", "checkpoint_info", "describe", "load_checkpoint", "save_checkpoint", "save_untrained", "weights_only"]


def build_model(name_or_config: str | RAFTStereoConfig | PSMNetConfig | CFNetConfig | dict = "raft-stereo",
                **overrides) -> nn.Module:
    """A fresh model from a name in MODEL_CONFIGS, a config, or a config dict (``{"arch": "psmnet",
    ...}``; RAFT-Stereo when it has no "arch"); ``overrides`` replace config fields, e.g.
    ``build_model("tiny", corr="lean")``. The model's ``config_name`` records the name it started from."""
    config_name = None
    if isinstance(name_or_config, str):
        if name_or_config not in MODEL_CONFIGS:
            raise LearnerError(f"unknown model preset {name_or_config!r}: choose one of {sorted(MODEL_CONFIGS)}")
        config_name, config = name_or_config, MODEL_CONFIGS[name_or_config]
    elif isinstance(name_or_config, dict):
        fields = dict(name_or_config)
        arch = fields.pop("arch", RAFTStereo.arch)
        if arch not in ARCHS:
            raise LearnerError(f"unknown model arch {arch!r}: choose one of {sorted(ARCHS)}")
        config = from_dict(ARCHS[arch][1], fields, source=f"{arch} model config")
    else:
        config = name_or_config
    model_cls, config_cls = ARCHS[arch_of(config)]
    if overrides:
        config = from_dict(config_cls, {**to_dict(config), **overrides}, source=f"{arch_of(config)} model options")
    return model_cls(config, config_name=config_name)


def save_untrained(path: str | Path, name: str, seed: int, info: dict | None = None) -> Path:
    """The network of model config ``name`` as a training run starts it (built after ``torch.manual_seed(seed)``,
    as the Learner does), saved as a checkpoint: the floor a trained model is scored against."""
    torch.manual_seed(seed)
    return save_checkpoint(path, build_model(name), {"step": 0, "seed": seed, **(info or {})})


def describe(name: str) -> dict:
    """Summary of a model config: {"model", "arch", "params", and every config field (n_downsample, ...)}."""
    model = build_model(name)
    return {"model": name, "arch": model.arch, "params": sum(p.numel() for p in model.parameters()),
            **to_dict(model.config)}
