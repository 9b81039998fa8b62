"""Photometric consistency of a rendered triplet under its own disparity: the check that a
triplet's labels agree with its views (the triplet quality gate, tests, benchmarks/nerf.py).

Conventions: rectified views, disparity d >= 0 in pixels of the center view; a center pixel
(x, y) is seen at x - d in the right view and at x + d in the left view.
"""
from __future__ import annotations

import numpy as np


def warp_error(center: np.ndarray, other: np.ndarray, shift: np.ndarray, mask: np.ndarray) -> float:
    """Mean absolute error (8-bit levels) between `center` [H,W,3] and `other` sampled at
    x + shift [H,W] (linear interpolation along the row), over `mask` [H,W] pixels whose sample
    lies inside the image."""
    H, W = shift.shape
    x = np.arange(W)[None, :] + shift                                  # [H,W] source columns
    inside = (x >= 0) & (x <= W - 1) & mask
    x0 = np.clip(np.floor(x).astype(int), 0, W - 2)
    f = np.clip(x - x0, 0.0, 1.0)[..., None]
    rows = np.arange(H)[:, None]
    img = other.astype(np.float64)
    warped = img[rows, x0] * (1 - f) + img[rows, x0 + 1] * f          # [H,W,3]
    return float(np.abs(warped - center.astype(np.float64))[inside].mean())


def warp_ratios(record: dict, ao_threshold: float = 0.5) -> tuple[float, float]:
    """(right, left): the warp error of the right (left) view warped to the center by -d (+d),
    over the warp error without any shift, on pixels with AO >= ao_threshold. Well below 1 when
    the disparity explains the views; about 1 or more when it does not."""
    d = record["disparity"].astype(np.float64)
    mask = record["ao"].astype(np.float32) >= ao_threshold
    zero = np.zeros_like(d)
    return tuple(warp_error(record["center"], record[view], sign * d, mask)
                 / max(warp_error(record["center"], record[view], zero, mask), 1e-9)
                 for view, sign in (("right", -1.0), ("left", 1.0)))

