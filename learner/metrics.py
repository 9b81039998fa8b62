"""Stereo error metrics (paper Sec. 4.2 protocol), per image and averaged over images.

Per region (All = finite GT > 0; Noc = All and the non-occluded mask):
- ``epe``: mean |d_pred - d_gt| in pixels;
- ``bad1``..``bad4``: percent of pixels with error > 1, 2, 3, 4 px; ``bad_tau``: the same at
  the configurable threshold tau;
- ``d1``: KITTI D1, percent with error > 3 px AND > 5 % of the GT disparity.
No max-disparity mask. A prediction at another size is resized to the GT size and its values
scaled by gt_W / pred_W. Non-finite predicted pixels are scored as disparity 0.
"""
from __future__ import annotations

import cv2
import numpy as np

from learner.errors import LearnerError

BAD_THRESHOLDS = (1.0, 2.0, 3.0, 4.0)
METRIC_KEYS = ("epe", "bad1", "bad2", "bad3", "bad4", "bad_tau", "d1")


def match_size(pred: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Resize a [h,w] disparity to ``shape`` = (H, W) and rescale its values by W / w."""
    pred = np.nan_to_num(np.asarray(pred, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    if pred.shape == tuple(shape):
        return pred
    height, width = shape
    resized = cv2.resize(pred, (width, height), interpolation=cv2.INTER_LINEAR)
    return resized * np.float32(width / pred.shape[1])


def region_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, tau: float) -> dict | None:
    """Metrics over the pixels of ``mask`` (bool [H,W]); None when the mask is empty."""
    if not mask.any():
        return None
    truth = gt[mask].astype(np.float64)
    err = np.abs(pred[mask].astype(np.float64) - truth)
    figures = {"epe": float(err.mean())}
    for t in BAD_THRESHOLDS:
        figures[f"bad{int(t)}"] = float((err > t).mean() * 100.0)
    figures["bad_tau"] = float((err > tau).mean() * 100.0)
    figures["d1"] = float(((err > 3.0) & (err > 0.05 * truth)).mean() * 100.0)
    return figures


def image_metrics(pred: np.ndarray, gt: np.ndarray, noc: np.ndarray | None = None,
                  tau: float = 2.0) -> dict:
    """``{"all": {...}, "noc": {...} | None}`` for one image (GT float [H,W], NaN/inf/<=0 unknown)."""
    gt = np.asarray(gt, dtype=np.float32)
    if gt.ndim != 2:
        raise LearnerError(f"ground truth must be [H,W], got shape {gt.shape}")
    if noc is not None and noc.shape != gt.shape:
        raise LearnerError(f"noc mask {noc.shape} and ground truth {gt.shape} differ in size")
    pred = np.asarray(pred)
    if pred.ndim < 2 or pred.size != pred.shape[-2] * pred.shape[-1]:
        raise LearnerError(f"prediction must be one [H,W] map (leading axes of size 1 allowed), got {pred.shape}")
    pred = match_size(pred.reshape(pred.shape[-2:]), gt.shape)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt > 0)
    return {"all": region_metrics(pred, gt, valid, tau),
            "noc": None if noc is None else region_metrics(pred, gt, valid & noc.astype(bool), tau)}


def mean_metrics(per_image: list[dict | None]) -> dict | None:
    """Mean of each figure over the images that have the region (None entries skipped)."""
    present = [m for m in per_image if m is not None]
    if not present:
        return None
    return {k: float(np.mean([m[k] for m in present])) for k in METRIC_KEYS}
