"""The gates a rendered triplet passes before it is written: finite values, enough AO-confident
pixels, no one-colour view, and photometric consistency under its own disparity (the side views
warped to the center by the label must explain it).

Conventions: rectified views, disparity d >= 0 in pixels of the center view; a center pixel
(x, y) is seen at x - d in the right view and at x + d in the left view. Errors are absolute
differences in 8-bit levels, averaged over the colour channels.
"""
from __future__ import annotations

import numpy as np
import torch

from factory.triplets.config import TripletConfig

REJECT_NON_FINITE = "non_finite"
REJECT_LOW_AO = "low_ao"
REJECT_PHOTOMETRIC = "photometric"
REJECT_FLAT = "flat_image"          # a view all one colour (the buffer refuses those too)


def quality_reason(views: dict, config: TripletConfig) -> str | None:
    """The quality gate on a render dict of (left, center, right) views or of the center view
    alone (the center is the middle view either way): None to keep it, else the reason
    ``non_finite`` (a NaN/inf in any rendered array) or ``low_ao`` (fewer than min_ao_fraction
    of the center pixels with AO >= ao_threshold)."""
    if not all(bool(torch.isfinite(views[key]).all()) for key in views):
        return REJECT_NON_FINITE
    center_ao = views["ao"][len(views["ao"]) // 2]
    covered = (center_ao >= config.ao_threshold).float().mean()
    if float(covered) < config.min_ao_fraction:
        return REJECT_LOW_AO
    return None


def photometric_reject(record: dict, config: TripletConfig) -> bool:
    """True when the side views of the triplet, warped to the center by its disparity, do not
    explain the center (a warp ratio above max_warp_ratio on AO-confident pixels): a label
    that disagrees with its own views, e.g. a NeRF floater or a wrong depth."""
    if not config.max_warp_ratio:
        return False
    return warp_ratio(record, config.ao_threshold) > config.max_warp_ratio



def pixel_warp_error(center: np.ndarray, other: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the error between `center` [H,W,3] and `other` sampled at x + shift [H,W]
    (linear interpolation along the row) -> (error [H,W], inside [H,W]: the sample lies in the
    image)."""
    H, W = shift.shape
    x = np.arange(W)[None, :] + shift                                  # [H,W] source columns
    inside = (x >= 0) & (x <= W - 1)
    x0 = np.clip(np.floor(x).astype(int), 0, W - 2)
    f = np.clip(x - x0, 0.0, 1.0)[..., None]
    rows = np.arange(H)[:, None]
    img = other.astype(np.float64)
    warped = img[rows, x0] * (1 - f) + img[rows, x0 + 1] * f          # [H,W,3]
    return np.abs(warped - center.astype(np.float64)).mean(axis=-1), inside


def warp_error(center: np.ndarray, other: np.ndarray, shift: np.ndarray, mask: np.ndarray) -> float:
    """Mean pixel_warp_error over the `mask` [H,W] pixels whose sample lies inside the image."""
    error, inside = pixel_warp_error(center, other, shift)
    return float(error[inside & mask].mean())


def warp_ratio(record: dict, ao_threshold: float = 0.5) -> float:
    """How much of the triplet's photometric error its disparity explains away, on pixels with
    AO >= ao_threshold: per pixel the better of the right view warped by -d and the left view
    warped by +d (a pixel the right view cannot see is seen by the left one: the triplet's
    occlusion handling, as in the NS loss), averaged, over the same average of the better
    unwarped side view. Well below 1 when the disparity explains the views; about 1 or more
    when it does not; nan when no confident pixel is seen by a warped side view."""
    d = record["disparity"].astype(np.float64)
    mask = record["ao"].astype(np.float32) >= ao_threshold
    zero = np.zeros_like(d)
    warped, unwarped = np.full(d.shape, np.inf), np.full(d.shape, np.inf)     # inf: no side view sees it
    for view, sign in (("right", -1.0), ("left", 1.0)):
        error, inside = pixel_warp_error(record["center"], record[view], sign * d)
        warped = np.where(inside, np.minimum(warped, error), warped)
        unwarped = np.minimum(unwarped, pixel_warp_error(record["center"], record[view], zero)[0])
    pixels = mask & np.isfinite(warped)
    if not pixels.any():
        return float("nan")
    return float(warped[pixels].mean() / max(unwarped[pixels].mean(), 1e-9))
