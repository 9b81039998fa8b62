"""Sharp frames from a video: the sharpest frame of each of M equal time segments.

Sharpness is the variance of the Laplacian of the grey frame (at most 480 px wide, so the
measure does not depend on the video's resolution). Choosing the best frame of each segment
skips motion-blurred frames relative to their neighbours; a chosen frame that is still much
blurrier than the video's median (below ``min_relative_sharpness`` of it) is dropped.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from factory.errors import FactoryError
from factory.scenes.images import downscale_image, write_image

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
SHARPNESS_WIDTH = 480


def sharpness(bgr: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image, measured at <= 480 px width."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    if grey.shape[1] > SHARPNESS_WIDTH:
        s = SHARPNESS_WIDTH / grey.shape[1]
        grey = cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


def _open(path: Path) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FactoryError(f"{path}: cannot open the video (unsupported codec or corrupt file)")
    return cap


def choose_frames(scores: np.ndarray, count: int, min_relative_sharpness: float = 0.3) -> list[int]:
    """Indices of the sharpest frame in each of `count` equal segments of scores [N]."""
    edges = np.linspace(0, len(scores), min(count, len(scores)) + 1).round().astype(int)
    chosen = [a + int(np.argmax(scores[a:b])) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    floor = min_relative_sharpness * float(np.median(scores))
    return [i for i in chosen if scores[i] >= floor]


def extract_frames(video: Path, out_dir: Path, max_images: int = 100, downscale: int = 1) -> list[str]:
    """Write ~max_images sharp frames as out_dir/frame_NNNNNN.jpg (N = frame index); returns names."""
    cap = _open(video)
    scores = []
    ok, frame = cap.read()
    while ok:
        scores.append(sharpness(frame))
        ok, frame = cap.read()
    cap.release()
    if not scores:
        raise FactoryError(f"{video}: the video has no readable frames")
    keep = set(choose_frames(np.array(scores), max_images))
    out_dir.mkdir(parents=True, exist_ok=True)
    names = []
    cap = _open(video)
    for index in range(len(scores)):
        ok, frame = cap.read()
        if not ok:
            break
        if index in keep:
            name = f"frame_{index:06d}.jpg"
            write_image(out_dir / name, downscale_image(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), downscale))
            names.append(name)
    cap.release()
    return names
