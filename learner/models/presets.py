"""Named RAFT-Stereo configurations, each with its default train/test iteration counts.

- ``raft-stereo``: the paper's network (~11.1M parameters; 1/4 resolution, 3 GRU levels).
- ``raft-stereo-realtime``: RAFT-Stereo's fast variant — shared context/feature backbone,
  1/8 resolution, 2 GRU levels, slow-fast GRU, 7 test iterations.
- ``tiny``: a few hundred thousand parameters at 1/8 resolution with 2 GRU levels, for CPU
  training in tests and on laptops (128x256 crops, batch 2).
"""
from __future__ import annotations

from learner.models.raft_stereo import RAFTStereoConfig

PRESETS: dict[str, RAFTStereoConfig] = {
    "raft-stereo": RAFTStereoConfig(),
    "raft-stereo-realtime": RAFTStereoConfig(
        n_downsample=3, n_gru_layers=2, shared_backbone=True, slow_fast_gru=True,
        train_iters=22, test_iters=7),
    "tiny": RAFTStereoConfig(
        n_downsample=3, n_gru_layers=2, hidden_dim=32, encoder_dims=(16, 24, 32), feature_dim=64,
        motion_dim=32, motion_width=32, head_dim=64, train_iters=8, test_iters=12),
}
