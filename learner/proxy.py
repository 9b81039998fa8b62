"""SGM proxy labels for the ablation rows (B) and (D) of the paper's Tab. 1, computed on the fly.

Labels come from OpenCV StereoSGBM with a left-right check (learner.sgbm) on the crops the
network sees, so they share its geometry. Returned as (labels, confidence) [B,1,H,W] on the
images' device: disparity in pixels of the center view (0 where SGBM gave nothing) and a
confidence of 1 where the label is valid, 0 elsewhere, ready for `ns_loss` with eta "threshold".
"""
from __future__ import annotations

import numpy as np
import torch

from learner.sgbm import sgbm_disparity

AGREEMENT_PX = 1.0   # "sgm-triplet": both pairs' labels must agree within this many pixels


def _uint8(images: torch.Tensor) -> np.ndarray:
    """[B,3,H,W] in [0,1] -> uint8 [B,H,W,3] (C-contiguous, as OpenCV wants)."""
    return np.ascontiguousarray((images.detach().clamp(0, 1) * 255 + 0.5).to(torch.uint8)
                                .permute(0, 2, 3, 1).cpu().numpy())


def _center_from_left(left: np.ndarray, center: np.ndarray, num_disparities: int | None) -> np.ndarray:
    """Center-view disparity from the (left, center) pair: mirror both, center becomes the reference.

    In mirrored images the left view's match of mirrored center column x' lies at x' - d.
    """
    mirrored = sgbm_disparity(np.ascontiguousarray(center[:, ::-1]), np.ascontiguousarray(left[:, ::-1]),
                              num_disparities=num_disparities)
    return mirrored[:, ::-1]


def sgm_labels(center: torch.Tensor, right: torch.Tensor, left: torch.Tensor | None = None,
               num_disparities: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """SGBM labels of the center view from (center, right), and from (left, center) when given.

    With both pairs ("sgm-triplet"): where both labels are valid and agree within AGREEMENT_PX
    their mean is kept, where they disagree the pixel is dropped, where only one is valid (an
    occlusion of the other pair) that one is kept. Images [B,3,H,W] in [0,1].
    """
    centers, rights = _uint8(center), _uint8(right)
    lefts = _uint8(left) if left is not None else None
    out = []
    for i in range(len(centers)):
        disp = sgbm_disparity(centers[i], rights[i], num_disparities=num_disparities)
        if lefts is not None:
            other = _center_from_left(lefts[i], centers[i], num_disparities)
            both = np.isfinite(disp) & np.isfinite(other)
            with np.errstate(invalid="ignore"):
                agree = both & (np.abs(disp - other) <= AGREEMENT_PX)
            merged = np.where(np.isfinite(disp), disp, other)
            merged = np.where(agree, 0.5 * (disp + other), merged)
            disp = np.where(both & ~agree, np.nan, merged)
        out.append(disp.astype(np.float32))
    labels = torch.from_numpy(np.stack(out)).unsqueeze(1).to(center.device)     # [B,1,H,W]
    valid = torch.isfinite(labels)
    return torch.where(valid, labels, torch.zeros_like(labels)), valid.to(labels.dtype)
