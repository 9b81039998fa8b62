"""Pictures of disparity maps and of their errors, each with a labelled colour bar (OpenCV).

Disparities are in pixels; NaN/inf (unknown) is drawn black. Images are uint8 RGB [H,W,3].
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from learner.errors import LearnerError
from learner.metrics import match_size

BAR_WIDTH = 18       # colour strip width (pixels)
LABEL_WIDTH = 56     # room for tick labels right of the strip


def colorize(values: np.ndarray, vmin: float, vmax: float, colormap: int = cv2.COLORMAP_MAGMA) -> np.ndarray:
    """uint8 RGB [H,W,3] of ``values`` mapped linearly from [vmin, vmax]; non-finite -> black."""
    values = np.asarray(values, dtype=np.float32)
    span = max(vmax - vmin, 1e-6)
    scaled = np.clip((np.nan_to_num(values, nan=vmin, posinf=vmin, neginf=vmin) - vmin) / span, 0, 1)
    rgb = cv2.applyColorMap((scaled * 255).astype(np.uint8), colormap)[:, :, ::-1]
    rgb[~np.isfinite(values)] = 0
    return np.ascontiguousarray(rgb)


def add_colour_bar(image: np.ndarray, vmin: float, vmax: float, unit: str = "px",
                   colormap: int = cv2.COLORMAP_MAGMA, ticks: int = 5) -> np.ndarray:
    """``image`` with a vertical colour bar (top = vmax) and tick labels appended on the right;
    ``unit`` (e.g. "px"; "" for a unitless quantity) follows the top tick's value."""
    h = image.shape[0]
    ramp = np.linspace(vmax, vmin, h, dtype=np.float32)[:, None].repeat(BAR_WIDTH, axis=1)  # [H,BAR]
    strip = colorize(ramp, vmin, vmax, colormap)
    labels = np.full((h, LABEL_WIDTH, 3), 255, dtype=np.uint8)
    scale = 0.35 if h < 300 else 0.45
    for i in range(ticks):
        y = int(round(i * (h - 1) / (ticks - 1)))
        value = vmax - i * (vmax - vmin) / (ticks - 1)
        baseline = min(max(y + 4, 10), h - 3)
        text = f"{value:.1f}{unit if i == 0 else ''}"  # the unit once, on the top tick
        cv2.putText(labels, text, (3, baseline), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    gap = np.full((h, 4, 3), 255, dtype=np.uint8)
    return np.concatenate([image, gap, strip, labels], axis=1)


def disparity_picture(disparity: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """Colorized disparity with a colour bar; the range defaults to the 1st-99th percentile."""
    finite = disparity[np.isfinite(disparity)]
    if vmin is None:
        vmin = float(np.percentile(finite, 1)) if finite.size else 0.0
    if vmax is None:
        vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    vmax = max(vmax, vmin + 1e-3)
    return add_colour_bar(colorize(disparity, vmin, vmax), vmin, vmax)


def ao_picture(ao: np.ndarray) -> np.ndarray:
    """Colorized ambient occlusion (a confidence in [0, 1], no unit) with a 0..1 colour bar."""
    return add_colour_bar(colorize(np.asarray(ao, np.float32), 0.0, 1.0), 0.0, 1.0, unit="")


def error_picture(pred: np.ndarray, gt: np.ndarray, tau: float = 2.0) -> np.ndarray:
    """|pred - gt| in pixels (pred resized to the GT like the metrics), 0..4*tau; no GT = black."""
    pred = match_size(pred, gt.shape)
    error = np.where(np.isfinite(gt) & (gt > 0), np.abs(pred - gt), np.nan)
    top = 4.0 * tau
    return add_colour_bar(colorize(error, 0.0, top, cv2.COLORMAP_JET), 0.0, top, colormap=cv2.COLORMAP_JET)


def save_rgb(path: str | Path, image: np.ndarray) -> None:
    """Write a uint8 RGB image (PNG/JPEG by suffix)."""
    if not cv2.imwrite(str(path), np.ascontiguousarray(image[:, :, ::-1])):
        raise LearnerError(f"{path}: could not write picture (check the folder and the .png/.jpg suffix)")
