"""The picture TensorBoard shows of a training step: what the network saw, what it was taught and
what it predicted, side by side."""
from __future__ import annotations

import numpy as np
import torch

from learner.augment import Views
from learner.visualize import colorize


def step_picture(views: Views, labels: torch.Tensor, prediction: torch.Tensor) -> np.ndarray:
    """uint8 [H,3W,3] of sample 0: center crop | label disparity | prediction, one colour scale
    (0 to the largest valid label, px; labels <= 0 shown as missing)."""
    center = (views.center[0].permute(1, 2, 0).clamp(0, 1) * 255).byte().cpu().numpy()
    label = labels[0, 0].float().cpu().numpy()
    pred = prediction[0, 0].detach().float().cpu().numpy()
    good = label[np.isfinite(label) & (label > 0)]
    vmax = float(good.max()) if good.size else float(max(pred.max(), 1.0))
    label = np.where(label > 0, label, np.nan)
    return np.concatenate([center, colorize(label, 0.0, vmax), colorize(pred, 0.0, vmax)], axis=1)
