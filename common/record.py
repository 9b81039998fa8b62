"""The triplet record and the learner batch: the one spec of their fields, and its validation.

A triplet record is what the factory's record builder (`factory.triplets.sampling.triplet_record`)
makes, `buffer.Writer.write` stores and `buffer.Store.read_slot` gives back: a plain dict, typed
as `TripletRecord`, of five arrays of one size H x W pixels and a ``meta`` map (`TripletMeta`).
Each array's dtype, trailing shape, unit and value range are its `ArrayField`, attached to its
key of `TripletRecord` (``Annotated``): adding a field is one line here, plus the migration of
the stores written without it (a store's arrays are made from `ARRAYS`; a store of an older
``buffer.store.SCHEMA_VERSION`` is refused on open, so that migration is a new schema number).

`ARRAYS` is in the record's order, which is also the order the buffer writes the arrays and
hashes them (`CHECKSUM_ORDER`: XXH3-64 of each array's C-order bytes, kept in the meta row).
A learner batch (`buffer.Reader.next_batch`) holds each field as a contiguous torch tensor of
`ArrayField.batch_dtype` and shape ``[B] + shape(H, W)`` (AO widened to float32 for the loss),
and ``"meta"``: a list of the B stored meta rows (the record's meta plus the buffer's ``slot``,
``version``, ``inserted``, ``summary`` and checksums).

Conventions: OpenCV cameras (x right, y down, z forward); the right camera is the center one
moved by +b along its own x axis, the left by -b; the right-image pixel of center pixel x is at
``x - d``, the left-image one at ``x + d``, with ``d = b * fx / z`` (z: the center's z-depth).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Annotated, Mapping, TypedDict, get_type_hints

import numpy as np

from common.images import one_colour


@dataclass(frozen=True)
class ArrayField:
    """One array of the triplet record."""

    dtype: str
    """numpy dtype the record and the buffer hold it in."""
    channels: tuple[int, ...]
    """trailing shape after (H, W): (3,) for an RGB image, () for a per-pixel value."""
    unit: str
    """what one value means (pixels, 8-bit intensity, a fraction)."""
    low: float
    """smallest valid value (inclusive)."""
    high: float
    """largest valid value (inclusive; inf: unbounded, though always finite)."""
    batch_dtype: str
    """torch dtype of the field in a learner batch (the name in the `torch` module)."""
    doc: str
    """what the array holds, and why."""
    name: str = ""
    """its key in the record (and the buffer's array name); set from `TripletRecord`."""

    def shape(self, height: int, width: int) -> tuple[int, ...]:
        """The array's shape in a record of `height` x `width` pixels."""
        return (int(height), int(width)) + self.channels

    def batch_shape(self, batch: int, height: int, width: int) -> tuple[int, ...]:
        """The field's shape in a learner batch of `batch` records."""
        return (int(batch),) + self.shape(height, width)


def _view(doc: str) -> ArrayField:
    return ArrayField("uint8", (3,), "8-bit sRGB intensity", 0, 255, "uint8", doc)


class TripletMeta(TypedDict):
    """The ``meta`` map of a triplet record (plain msgpack-able values)."""

    scene: str                       # the scene's name (non-empty): what the buffer balances and counts by
    baseline: float                  # b, normalized scene units
    K: list[list[float]]             # 3x3 intrinsics of all three views, pixels of the record
    pose: list[list[float]]          # 3x4 cam_from_world of the center view
    nerf_version: str                # the renderer's version (a NeRF checkpoint's, or the synth caster's)
    render_seconds: float            # wall seconds the triplet took to sample, render and gate


class TripletRecord(TypedDict):
    """A rendered triplet: three rectified views, the center's disparity and AO, and its meta."""

    left: Annotated[np.ndarray, _view("left view: the center camera moved by -b along its x axis")]
    center: Annotated[np.ndarray, _view("center view: the sampled pose; the labels are of this view")]
    right: Annotated[np.ndarray, _view("right view: the center camera moved by +b along its x axis")]
    disparity: Annotated[np.ndarray, ArrayField(
        "float32", (), "pixels", 0.0, float("inf"), "float32",
        "disparity of the center view, d = b * fx / z, positive; 0 where no surface was hit")]
    ao: Annotated[np.ndarray, ArrayField(
        "float16", (), "fraction", 0.0, 1.0, "float32",
        "the confidence of the center view's disparity: its ambient occlusion (accumulated opacity), "
        "times a factor for the spread of the ray's depth when the factory's triplets.spread_scale > 0 "
        "(float16 halves the bytes)")]
    meta: TripletMeta


ARRAYS: tuple[ArrayField, ...] = tuple(
    replace(hint.__metadata__[0], name=key)
    for key, hint in get_type_hints(TripletRecord, include_extras=True).items() if hasattr(hint, "__metadata__"))
FIELDS: dict[str, ArrayField] = {spec.name: spec for spec in ARRAYS}
NAMES: tuple[str, ...] = tuple(FIELDS)
CHECKSUM_ORDER: tuple[str, ...] = NAMES   # the order the buffer writes and hashes the arrays
LEFT, CENTER, RIGHT, DISPARITY, AO = ARRAYS
VIEWS: tuple[str, ...] = (LEFT.name, CENTER.name, RIGHT.name)   # the images, in camera order (x: -b, 0, +b)

# float16 bit patterns 0..0x3C00 are exactly the values 0..1 (AO's range); -0.0 is valid too
_AO_HIGH = np.float16(AO.high).view(np.uint16)
_NEGATIVE_ZERO = np.float16(-0.0).view(np.uint16)


def layout_problem(arrays: Mapping, height: int, width: int) -> tuple[str, str] | None:
    """(reason, detail) of the first field of `ARRAYS` in `arrays` (a record, or its arrays)
    that is missing (``missing_array``), of another dtype (``wrong_dtype``) or another shape at
    `height` x `width` pixels (``wrong_shape``); None when every field fits. The detail names
    the field and what it must be."""
    for spec in ARRAYS:
        value = arrays.get(spec.name)
        shape = spec.shape(height, width)
        want = f"record field '{spec.name}' must be {spec.dtype} {shape}"
        if not isinstance(value, np.ndarray):
            return "missing_array", f"{want}, got {'missing' if value is None else type(value).__name__}"
        if value.dtype != np.dtype(spec.dtype):
            return "wrong_dtype", f"{want}, got {value.dtype} {value.shape}"
        if value.shape != shape:
            return "wrong_shape", f"{want}, got {value.dtype} {value.shape}"
    return None


def _pixels(count: int, what: str) -> str:
    return f"{count} {what} pixel{'' if count == 1 else 's'}"


def content_problem(arrays: Mapping) -> tuple[str, str] | None:
    """(reason, detail) of the first value outside its field's range in arrays of the record's
    layout, else None. Reasons: ``nan_disparity``, ``negative_disparity`` (zero is allowed),
    ``infinite_disparity``, ``ao_out_of_range`` (NaN included) and ``flat_image`` (a view all
    one colour: a render that saw nothing). Min / max reductions only, AO through its float16
    bit patterns (numpy's float16 reductions are many times slower)."""
    disparity = arrays[DISPARITY.name]
    low, high = float(disparity.min()), float(disparity.max())  # NaN propagates through both
    if np.isnan(low) or np.isnan(high):
        return "nan_disparity", f"disparity has {_pixels(np.count_nonzero(np.isnan(disparity)), 'NaN')}"
    if low < DISPARITY.low:
        return "negative_disparity", (f"disparity has {_pixels(np.count_nonzero(disparity < DISPARITY.low), 'negative')} "
                                      f"(min {low:g} px); disparity must be >= {DISPARITY.low:g}")
    if np.isinf(high):
        return "infinite_disparity", f"disparity has {_pixels(np.count_nonzero(np.isinf(disparity)), 'infinite')}"
    bits = arrays[AO.name].view(np.uint16)
    if bits.max() > _AO_HIGH:  # above 1, negative, NaN or inf; or only -0.0, which is fine
        bad = (bits > _AO_HIGH) & (bits != _NEGATIVE_ZERO)
        if bad.any():
            return "ao_out_of_range", (f"ao has {_pixels(np.count_nonzero(bad), 'out-of-range')} "
                                       f"(outside [{AO.low:g}, {AO.high:g}], or NaN)")
    for name in VIEWS:
        if one_colour(arrays[name]):
            return "flat_image", f"image '{name}' is all one colour {arrays[name][0, 0].tolist()}"
    return None


def record_problem(arrays: Mapping, height: int, width: int) -> tuple[str, str] | None:
    """The first problem of a record's arrays, layout then values (`layout_problem`,
    `content_problem`), or None: what a record must pass to enter the buffer."""
    return layout_problem(arrays, height, width) or content_problem(arrays)
