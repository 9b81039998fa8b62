"""Named model configurations (``MODEL_CONFIGS``: what ``TrainConfig.model`` and ``--model``
name, e.g. ``tiny-quarter``) and the architectures they build.

- ``raft-stereo``: the paper's network (~11.1M parameters; 1/4 resolution, 3 GRU levels;
  22 training / 32 test iterations).
- ``raft-stereo-realtime``: RAFT-Stereo's fast variant — shared context/feature backbone,
  1/8 resolution, 2 GRU levels, slow-fast GRU, 7 test iterations.
- ``tiny``: ~0.6M-parameter RAFT-Stereo at 1/8 resolution with 2 GRU levels and 8/12
  iterations, for CPU training in tests and on laptops (256x128 crops, batch 2).
- ``tiny-quarter``: ``tiny`` at 1/4 resolution (its correlation and GRUs on 4x the pixels):
  finer output for small inputs, at a higher cost per step (benchmarks/README.md, "Figures
  behind the code").
- ``psmnet``: PSMNet stacked hourglass with d_max 256 (~5.22M parameters), the paper's
  second backbone.
- ``cfnet``: CFNet with d_max 256 (~22.24M parameters): fused 1/8-1/32 cost volume, then
  uncertainty-guided cascade stages at 1/4 and 1/2 (14 and 10 samples), the paper's third backbone.
"""
from __future__ import annotations

from dataclasses import replace

from learner.models.cfnet import CFNet, CFNetConfig
from learner.models.psmnet import PSMNet, PSMNetConfig
from learner.models.raft_stereo import RAFTStereo, RAFTStereoConfig

# arch name -> (model class, config class); checkpoints record the arch name.
ARCHS: dict[str, tuple[type, type]] = {
    RAFTStereo.arch: (RAFTStereo, RAFTStereoConfig),
    PSMNet.arch: (PSMNet, PSMNetConfig),
    CFNet.arch: (CFNet, CFNetConfig),
}

TINY = RAFTStereoConfig(
    n_downsample=3, n_gru_layers=2, hidden_dim=32, encoder_dims=(16, 24, 32), feature_dim=64,
    motion_dim=32, motion_width=32, head_dim=64, train_iters=8, test_iters=12)

MODEL_CONFIGS: dict[str, RAFTStereoConfig | PSMNetConfig | CFNetConfig] = {
    "raft-stereo": RAFTStereoConfig(),
    "raft-stereo-realtime": RAFTStereoConfig(
        n_downsample=3, n_gru_layers=2, shared_backbone=True, slow_fast_gru=True,
        train_iters=22, test_iters=7),
    "tiny": TINY,
    "tiny-quarter": replace(TINY, n_downsample=2),
    "psmnet": PSMNetConfig(max_disparity=256),
    "cfnet": CFNetConfig(max_disparity=256),
}


def arch_of(config: RAFTStereoConfig | PSMNetConfig | CFNetConfig) -> str:
    for name, (_, config_cls) in ARCHS.items():
        if isinstance(config, config_cls):
            return name
    raise TypeError(f"not a model config: {type(config).__name__}")
