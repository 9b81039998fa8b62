"""Disparity files: PFM (read/write, both byte orders) and 16-bit PNG (write; every GT reader
reads through ``learner.datasets.read_gt``, at the scale its dataset declares).

PFM: line 1 ``Pf`` (one channel) or ``PF`` (three), line 2 ``width height``, line 3 a scale
whose sign is the byte order (negative = little endian, positive = big endian; its magnitude
carries no meaning here), then float32 rows stored bottom-to-top. ``inf`` marks invalid
pixels in Middlebury files; arrays in memory use NaN, and ``write_pfm`` stores NaN as ``inf``.

16-bit PNG: ``value = round(d * scale)``, 0 = invalid. The scale belongs to the format: 256 in
KITTI's (and ``nsf predict --png16``'s default), 64 in ``nsf scene render``'s (the paper's).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from learner.errors import LearnerError


def _header_line(data: bytes, start: int, path: Path) -> tuple[str, int]:
    end = data.find(b"\n", start)
    if end < 0:
        raise LearnerError(f"{path}: truncated PFM header; not a PFM file")
    return data[start:end].decode("ascii", errors="replace").strip(), end + 1


def read_pfm(path: str | Path, invalid_to_nan: bool = True) -> np.ndarray:
    """Read a PFM file: float32 ``[H,W]`` (``Pf``) or ``[H,W,3]`` (``PF``), rows top-to-bottom.

    With ``invalid_to_nan`` every non-finite value (Middlebury's ``inf``) becomes NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise LearnerError(f"{path}: PFM file not found")
    data = path.read_bytes()
    kind, pos = _header_line(data, 0, path)
    if kind not in ("Pf", "PF"):
        raise LearnerError(f"{path}: not a PFM file (header {kind[:8]!r}, expected 'Pf' or 'PF')")
    dims, pos = _header_line(data, pos, path)
    scale_text, pos = _header_line(data, pos, path)
    try:
        width, height = (int(v) for v in dims.split())
        scale = float(scale_text)
    except ValueError:
        raise LearnerError(f"{path}: bad PFM header ({dims!r}, {scale_text!r})") from None
    channels = 3 if kind == "PF" else 1
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    count = width * height * channels
    if len(data) - pos < count * 4:
        raise LearnerError(f"{path}: PFM data truncated ({len(data) - pos} bytes for {width}x{height}x{channels})")
    values = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
    shape = (height, width, 3) if channels == 3 else (height, width)
    image = values.reshape(shape)[::-1].astype(np.float32)  # bottom-to-top rows -> top-to-bottom
    if invalid_to_nan:
        image[~np.isfinite(image)] = np.nan
    return image


def write_pfm(path: str | Path, image: np.ndarray, little_endian: bool = True) -> None:
    """Write float ``[H,W]`` or ``[H,W,3]`` (rows top-to-bottom) as PFM; NaN is stored as inf."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise LearnerError(f"write_pfm: need [H,W] or [H,W,3], got shape {image.shape}")
    image = np.where(np.isnan(image), np.float32(np.inf), image)
    kind = "PF" if image.ndim == 3 else "Pf"
    height, width = image.shape[:2]
    dtype = np.dtype("<f4") if little_endian else np.dtype(">f4")
    header = f"{kind}\n{width} {height}\n{-1.0 if little_endian else 1.0}\n".encode("ascii")
    Path(path).write_bytes(header + image[::-1].astype(dtype).tobytes())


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

