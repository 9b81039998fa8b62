"""Write one-channel PFM files (the factory's fixed-dataset export).

Format: ``Pf``, ``width height``, scale ``-1`` (negative = little-endian float32), then the
rows bottom-to-top. (learner/pfm.py reads and writes PFM for the learner; the factory may not
import the learner, hence this minimal writer.)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_pfm(path: str | Path, image: np.ndarray) -> None:
    """Write float [H,W] (rows top-to-bottom) as a little-endian ``Pf`` PFM file."""
    image = np.asarray(image, dtype="<f4")
    if image.ndim != 2:
        raise ValueError(f"write_pfm: need a [H,W] array, got shape {image.shape}")
    height, width = image.shape
    Path(path).write_bytes(f"Pf\n{width} {height}\n-1.0\n".encode("ascii") + image[::-1].tobytes())
