"""Classical stereo baseline: OpenCV StereoSGBM + left-right consistency check + hole filling.

Conventions: images are uint8 RGB ``[H,W,3]`` (or grey ``[H,W]``) of a rectified pair; the
returned disparity is in pixels of the left image, positive, with the left pixel at column
``x`` seen in the right image at ``x - d``. Invalid pixels (failed uniqueness, speckles, left
border, left-right check) are NaN unless ``fill_holes=True``, which fills every hole along its
row with the background (smaller) of the nearest valid disparities on either side.

The same function serves as the ``--method sgbm`` evaluation peer and as the SGM proxy label
of the NS loss's ablation row (B).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from learner.errors import LearnerError


NDISP_STEP = 16  # OpenCV StereoSGBM: numDisparities must be a positive multiple of this


@dataclass(frozen=True)
class SgbmConfig:
    """StereoSGBM settings. Disparities in pixels; penalties scale with channels x block area."""

    num_disparities: int          # search range [0, num_disparities), a multiple of NDISP_STEP
    block_size: int = 5           # odd matching window side (pixels)
    uniqueness: int = 10          # percent margin of the best cost over the second best
    speckle_window: int = 100     # largest speckle (pixels) to invalidate; 0 = off
    speckle_range: int = 2        # disparity variation (pixels) inside one connected component
    pre_filter_cap: int = 63      # clip of the x-derivative prefilter
    lr_tolerance: float = 1.0     # left-right check: max |d_left - d_right(x - d_left)| (pixels)
    mode: int = cv2.STEREO_SGBM_MODE_SGBM_3WAY


def round_up_16(value: float) -> int:
    """Smallest positive multiple of NDISP_STEP (16) that is >= value."""
    return max(NDISP_STEP, int(np.ceil(value / NDISP_STEP)) * NDISP_STEP)


def config_for(width: int, num_disparities: int) -> SgbmConfig:
    """Settings tuned by image size: the window and the speckle size grow with the width.

    Measured on the 35 legacy Middlebury pairs (~450 px wide): block 3 or 5, uniqueness 5-15,
    3-way or full 8-path SGBM all land within 0.6 points of bad-2; 3-way is the fastest, and
    unlike the full 8-path mode it needs no O(W x H x ndisp) buffer at Middlebury F size.
    """
    block = 5 if width <= 1400 else 7
    speckle = int(100 * max(1.0, width / 640) ** 2)
    return SgbmConfig(num_disparities=round_up_16(num_disparities), block_size=block,
                      speckle_window=speckle)


def _matcher(cfg: SgbmConfig, channels: int) -> cv2.StereoSGBM:
    area = cfg.block_size * cfg.block_size
    return cv2.StereoSGBM.create(
        minDisparity=0, numDisparities=cfg.num_disparities, blockSize=cfg.block_size,
        P1=8 * channels * area, P2=32 * channels * area, disp12MaxDiff=-1,
        preFilterCap=cfg.pre_filter_cap, uniquenessRatio=cfg.uniqueness,
        speckleWindowSize=cfg.speckle_window, speckleRange=cfg.speckle_range, mode=cfg.mode)


def _raw(matcher: cv2.StereoSGBM, left: np.ndarray, right: np.ndarray, ndisp: int) -> np.ndarray:
    """One SGBM pass: float32 [H,W] pixels, NaN where SGBM found no match.

    SGBM leaves its first ``ndisp`` columns unmatched; both images are padded on the left by
    ``ndisp`` replicated columns so every real column is searched, then the pad is cut off.
    A match that would land outside the right image (d > x) is dropped.
    """
    pad = ((0, 0), (ndisp, 0)) + (((0, 0),) if left.ndim == 3 else ())
    fixed = matcher.compute(np.pad(left, pad, mode="edge"), np.pad(right, pad, mode="edge"))
    fixed = fixed[:, ndisp:]  # int16 [H,W], disparity x16
    disp = fixed.astype(np.float32) / 16.0
    columns = np.arange(disp.shape[1], dtype=np.float32)[None, :]
    disp[(fixed < 0) | (disp > columns)] = np.nan
    return disp


def _right_view(matcher: cv2.StereoSGBM, left: np.ndarray, right: np.ndarray, ndisp: int) -> np.ndarray:
    """Right-view disparity (right x + d = left x) by mirroring both images and swapping them."""
    return _raw(matcher, right[:, ::-1], left[:, ::-1], ndisp)[:, ::-1]


def lr_consistent(disp_left: np.ndarray, disp_right: np.ndarray, tolerance: float) -> np.ndarray:
    """bool [H,W]: left disparity agrees with the right-view disparity at its match x - d."""
    h, w = disp_left.shape
    xs = np.arange(w, dtype=np.float32)[None, :]
    target = np.rint(xs - np.nan_to_num(disp_left, nan=0.0)).astype(np.int64)
    inside = np.isfinite(disp_left) & (target >= 0) & (target < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    back = disp_right[rows, np.clip(target, 0, w - 1)]
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(disp_left - back) <= tolerance)


def fill_holes_rowwise(disp: np.ndarray) -> np.ndarray:
    """Fill NaNs with the smaller of the nearest valid values left and right in the same row.

    Occlusions lie next to the background surface, whose disparity is the smaller one. A row
    with no valid pixel takes the image's smallest valid disparity (0 if there is none).
    """
    h, w = disp.shape
    valid = np.isfinite(disp)
    if valid.all():
        return disp.copy()
    cols = np.broadcast_to(np.arange(w)[None, :], (h, w))
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    from_left = np.where(left_idx >= 0, disp[rows, np.clip(left_idx, 0, w - 1)], np.inf)
    from_right = np.where(right_idx < w, disp[rows, np.clip(right_idx, 0, w - 1)], np.inf)
    filled = np.where(valid, disp, np.minimum(from_left, from_right))
    fallback = float(np.nanmin(disp)) if valid.any() else 0.0
    return np.where(np.isfinite(filled), filled, fallback).astype(np.float32)


COARSE_WIDTH = 320          # pixels: the coarse pass's largest width
COARSE_MIN_CONFIDENT = 0.05  # share of coarse pixels that must match for an estimate


def coarse_top_disparity(left: np.ndarray, right: np.ndarray) -> float | None:
    """The pair's largest disparities, cheaply: the 99th percentile of a coarse SGBM pass's
    confident disparities, in pixels of the full-size pair; None when under 5 % of the coarse
    pixels match (textureless or not a stereo pair).

    The pass runs at <= 320 px width (the pair area-filtered down) and searches up to half the
    coarse width; on the shared Middlebury sets it lands within a few pixels of the ground
    truth's own 99th percentile (benchmarks/README.md, "Auto scale").
    """
    w = left.shape[1]
    if w > COARSE_WIDTH:
        size = (COARSE_WIDTH, max(8, int(round(left.shape[0] * COARSE_WIDTH / w))))
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
    scale = left.shape[1] / w  # coarse pixels per full-resolution pixel
    coarse_range = round_up_16(left.shape[1] / 2)
    cfg = SgbmConfig(num_disparities=coarse_range, block_size=5, uniqueness=15)
    channels = 1 if left.ndim == 2 else left.shape[2]
    disp = _raw(_matcher(cfg, channels), left, right, coarse_range)
    good = disp[np.isfinite(disp)]
    if good.size < COARSE_MIN_CONFIDENT * disp.size:
        return None
    return float(np.percentile(good, 99)) / scale


def estimate_num_disparities(left: np.ndarray, right: np.ndarray) -> int:
    """Search range for an uncalibrated pair: :func:`coarse_top_disparity` plus 25 % and 8 px of
    margin (a multiple of 16); a quarter of the width when the coarse pass finds too little."""
    top = coarse_top_disparity(left, right)
    return round_up_16(left.shape[1] / 4) if top is None else round_up_16(1.25 * top + 8)


def sgbm_disparity(left_u8: np.ndarray, right_u8: np.ndarray, num_disparities: int | None = None,
                   lr_check: bool = True, fill_holes: bool = False) -> np.ndarray:
    """Disparity of the left image, float32 [H,W] pixels (NaN invalid unless ``fill_holes``).

    ``num_disparities``: the largest disparity to search (Middlebury calib ``ndisp``); None
    estimates it from a coarse pass. ``lr_check`` drops pixels whose right-view disparity
    disagrees by more than 1 px (occlusions, mismatches).
    """
    if left_u8.shape != right_u8.shape:
        raise LearnerError(f"sgbm: left {left_u8.shape} and right {right_u8.shape} differ in size; "
                           "pass a rectified pair of equal size")
    if left_u8.dtype != np.uint8 or right_u8.dtype != np.uint8:
        raise LearnerError(f"sgbm: images must be uint8 (got {left_u8.dtype}, {right_u8.dtype})")
    ndisp = num_disparities if num_disparities else estimate_num_disparities(left_u8, right_u8)
    cfg = config_for(left_u8.shape[1], ndisp)
    channels = 1 if left_u8.ndim == 2 else left_u8.shape[2]
    matcher = _matcher(cfg, channels)
    disp = _raw(matcher, left_u8, right_u8, cfg.num_disparities)
    if lr_check:
        disp_right = _right_view(matcher, left_u8, right_u8, cfg.num_disparities)
        disp = np.where(lr_consistent(disp, disp_right, cfg.lr_tolerance), disp, np.nan)
    disp = disp.astype(np.float32)
    return fill_holes_rowwise(disp) if fill_holes else disp
