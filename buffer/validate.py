"""What a triplet record must hold to enter the buffer; the first problem found, with its reason.

Reasons (the keys the coordinator counts per scene): ``missing_array``, ``wrong_dtype``,
``wrong_shape`` (the store's layout, `buffer.store.ARRAYS` at its height x width),
``nan_disparity``, ``infinite_disparity``, ``negative_disparity`` (pixels; zero is allowed),
``ao_out_of_range`` (AO outside [0, 1], NaN included) and ``flat_image`` (left, center or right
all one colour: a render that saw nothing). The content checks are min / max reductions, AO
through its float16 bit patterns since numpy's float16 reductions are many times slower; they
cost a fraction of a millisecond per record (benchmarks/README.md, "Figures behind the code").
"""
from __future__ import annotations

import numpy as np

from common.images import one_colour

_AO_ONE = np.float16(1.0).view(np.uint16)  # bit patterns 0..0x3C00 are the float16 values 0..1
_AO_NEGATIVE_ZERO = np.float16(-0.0).view(np.uint16)


def layout_problem(arrays: dict, layout: dict[str, tuple[tuple[int, ...], str]],
                   hw: tuple[int, int]) -> tuple[str, str] | None:
    """(reason, detail) of the first array of `layout` (name -> (trailing shape, dtype)) that is
    missing or not of that dtype and (height, width) + trailing shape; None when all fit."""
    for name, (tail, dtype) in layout.items():
        value = arrays.get(name)
        shape = tuple(hw) + tail
        if not isinstance(value, np.ndarray):
            got = "missing" if value is None else type(value).__name__
            return "missing_array", f"record field '{name}' must be {dtype} {shape}, got {got}"
        if value.dtype != np.dtype(dtype):
            return "wrong_dtype", f"record field '{name}' must be {dtype} {shape}, got {value.dtype} {value.shape}"
        if value.shape != shape:
            return "wrong_shape", f"record field '{name}' must be {dtype} {shape}, got {value.dtype} {value.shape}"
    return None


def _pixels(count: int, what: str) -> str:
    return f"{count} {what} pixel{'' if count == 1 else 's'}"


def content_problem(arrays: dict) -> tuple[str, str] | None:
    """(reason, detail) of the first bad value in a record of the buffer's layout, else None."""
    disparity = arrays["disparity"]
    low, high = float(disparity.min()), float(disparity.max())  # NaN propagates through both
    if np.isnan(low) or np.isnan(high):
        return "nan_disparity", f"disparity has {_pixels(np.count_nonzero(np.isnan(disparity)), 'NaN')}"
    if low < 0:
        return "negative_disparity", (f"disparity has {_pixels(np.count_nonzero(disparity < 0), 'negative')} "
                                      f"(min {low:g} px); disparity must be >= 0")
    if np.isinf(high):
        return "infinite_disparity", f"disparity has {_pixels(np.count_nonzero(np.isinf(disparity)), 'infinite')}"
    bits = arrays["ao"].view(np.uint16)
    if bits.max() > _AO_ONE:  # above 1, negative, NaN or inf; or only -0.0, which is fine
        bad = (bits > _AO_ONE) & (bits != _AO_NEGATIVE_ZERO)
        if bad.any():
            return "ao_out_of_range", f"ao has {_pixels(np.count_nonzero(bad), 'out-of-range')} (outside [0, 1], or NaN)"
    for name in ("left", "center", "right"):
        if one_colour(arrays[name]):
            return "flat_image", f"image '{name}' is all one colour {arrays[name][0, 0].tolist()}"
    return None
