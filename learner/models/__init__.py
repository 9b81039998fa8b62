"""Stereo networks: ``build_model(preset)``, checkpoints, presets and their description.

``model(left, right, iters=N)``: images [B,3,H,W] float 0..255 -> list of [B,1,H,W]
full-resolution POSITIVE disparities (right pixel of x at x - d), the last the final one.
"""
from __future__ import annotations

from learner.errors import LearnerError
from learner.models.checkpoint import load_checkpoint, save_checkpoint
from learner.models.presets import PRESETS
from learner.models.raft_stereo import RAFTStereo, RAFTStereoConfig

__all__ = ["PRESETS", "RAFTStereo", "RAFTStereoConfig", "build_model", "describe", "load_checkpoint",
           "save_checkpoint"]


def build_model(preset_or_config: str | RAFTStereoConfig | dict = "raft-stereo", **overrides) -> RAFTStereo:
    """A fresh model from a preset name, a config or a config dict; ``overrides`` replace config fields
    (e.g. ``build_model("tiny", corr="lean")``)."""
    preset = None
    if isinstance(preset_or_config, str):
        if preset_or_config not in PRESETS:
            raise LearnerError(f"unknown model preset {preset_or_config!r}: choose one of {sorted(PRESETS)}")
        preset, config = preset_or_config, PRESETS[preset_or_config]
    elif isinstance(preset_or_config, dict):
        config = RAFTStereoConfig.from_dict(preset_or_config)
    else:
        config = preset_or_config
    if overrides:
        config = RAFTStereoConfig.from_dict({**config.to_dict(), **overrides})
    return RAFTStereo(config, preset=preset)


def describe(preset: str) -> dict:
    """Summary of a preset: parameter count and the main architecture / iteration settings."""
    model = build_model(preset)
    c = model.config
    return {"preset": preset, "params": sum(p.numel() for p in model.parameters()),
            "n_downsample": c.n_downsample, "n_gru_layers": c.n_gru_layers, "hidden_dim": c.hidden_dim,
            "feature_dim": c.feature_dim, "shared_backbone": c.shared_backbone,
            "slow_fast_gru": c.slow_fast_gru, "train_iters": c.train_iters, "test_iters": c.test_iters}
