"""Checks on uint8 images shared by the factory's quality gate and the buffer's validation."""
from __future__ import annotations

import numpy as np


def one_colour(image: np.ndarray) -> bool:
    """Every pixel of `image` (uint8 [H,W,3]) the same colour; the first row decides most."""
    if not (image[0] == image[0, 0]).all():
        return False
    flat = image.reshape(-1)  # [H*W*3]
    return bool((flat[3:] == flat[:-3]).all())
