"""Stereo networks: ``build_model(preset)``, checkpoints, presets and their description.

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
from learner.models.checkpoint import load_checkpoint, save_checkpoint, weights_only
from learner.models.presets import ARCHS, PRESETS, arch_of
from learner.models.psmnet import PSMNet, PSMNetConfig
from learner.models.raft_stereo import RAFTStereo, RAFTStereoConfig

__all__ = ["ARCHS", "CFNet", "CFNetConfig", "PRESETS", "PSMNet", "PSMNetConfig", "RAFTStereo", "RAFTStereoConfig",
           "build_model", "describe", "load_checkpoint", "save_checkpoint", "save_untrained", "weights_only"]


def build_model(preset_or_config: str | RAFTStereoConfig | PSMNetConfig | CFNetConfig | dict = "raft-stereo",
                **overrides) -> nn.Module:
    """A fresh model from a preset name, a config, or a config dict (``{"arch": "psmnet", ...}``;
    RAFT-Stereo when it has no "arch"); ``overrides`` replace config fields, e.g.
    ``build_model("tiny", corr="lean")``. The model's ``preset`` records the name it started from."""
    preset = None
    if isinstance(preset_or_config, str):
        if preset_or_config not in PRESETS:
            raise LearnerError(f"unknown model preset {preset_or_config!r}: choose one of {sorted(PRESETS)}")
        preset, config = preset_or_config, PRESETS[preset_or_config]
    elif isinstance(preset_or_config, dict):
        fields = dict(preset_or_config)
        arch = fields.pop("arch", RAFTStereo.arch)
        if arch not in ARCHS:
            raise LearnerError(f"unknown model arch {arch!r}: choose one of {sorted(ARCHS)}")
        config = from_dict(ARCHS[arch][1], fields, source=f"{arch} model config")
    else:
        config = preset_or_config
    model_cls, config_cls = ARCHS[arch_of(config)]
    if overrides:
        config = from_dict(config_cls, {**to_dict(config), **overrides}, source=f"{arch_of(config)} model options")
    return model_cls(config, preset=preset)


def save_untrained(path: str | Path, preset: str, seed: int, info: dict | None = None) -> Path:
    """The network of ``preset`` as a training run starts it (built after ``torch.manual_seed(seed)``,
    as the Learner does), saved as a checkpoint: the floor a trained model is scored against."""
    torch.manual_seed(seed)
    return save_checkpoint(path, build_model(preset), {"step": 0, "seed": seed, **(info or {})})


def describe(preset: str) -> dict:
    """Summary of a preset: {"preset", "arch", "params", and every config field (n_downsample, ...)}."""
    model = build_model(preset)
    return {"preset": preset, "arch": model.arch, "params": sum(p.numel() for p in model.parameters()),
            **to_dict(model.config)}
