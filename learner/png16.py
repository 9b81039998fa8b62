"""16-bit disparity PNGs, written (every GT reader reads through ``learner.datasets.read_gt``, at
the scale its dataset declares): ``value = round(d * scale)``, 0 = invalid. The scale belongs to
the format: 256 in KITTI's (and ``nsf predict --png16``'s default), 64 in ``nsf scene render``'s
(the paper's). PFM files are read and written by common.pfm.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from learner.errors import LearnerError


def write_png16(path: str | Path, disparity: np.ndarray, scale: float = 256.0) -> None:
    """Write disparity ``[H,W]`` (pixels) as a 16-bit PNG ``round(d * scale)``; NaN/<=0 -> 0."""
    disparity = np.asarray(disparity, dtype=np.float64)
    top = 65535.0 / scale
    if np.nanmax(disparity, initial=0.0) > top:
        raise LearnerError(f"{path}: disparity above {top:.1f} px does not fit the PNG's 16 bits at "
                           f"scale {scale:g}; lower --png16-scale")
    valid = np.isfinite(disparity) & (disparity > 0)
    values = np.where(valid, np.rint(np.nan_to_num(disparity) * scale), 0).astype(np.uint16)
    if not cv2.imwrite(str(path), values):
        raise LearnerError(f"{path}: could not write PNG (check the folder exists and the name ends in .png)")
