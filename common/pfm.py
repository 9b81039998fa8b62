"""PFM float images, read and written: the factory's fixed datasets (``nsf scene render``) and
the learner's ground truth and predictions use this one module.

Format: line 1 ``Pf`` (one channel) or ``PF`` (three), line 2 ``width height``, line 3 a scale
whose sign is the byte order (negative = little endian, positive = big endian; its magnitude
carries no meaning here), then float32 rows stored bottom-to-top.

Unknown pixels: NaN in memory, ``inf`` on disk. ``inf`` is how Middlebury and ETH3D mark the
pixels without ground truth, so ``write_pfm`` stores NaN as ``inf`` (a rendered disparity's
unknown pixels then read as unknown in any tool that reads those datasets), and ``read_pfm``
turns every non-finite value back into NaN unless asked for the stored values
(``invalid_to_nan=False``, for readers that check what a file holds).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from common.errors import UserError


class PfmError(UserError):
    """A file that is missing, not PFM, or truncated; the message names it."""


def _header_line(data: bytes, start: int, path: Path) -> tuple[str, int]:
    end = data.find(b"\n", start)
    if end < 0:
        raise PfmError(f"{path}: truncated PFM header; not a PFM file")
    return data[start:end].decode("ascii", errors="replace").strip(), end + 1


def read_pfm(path: str | Path, invalid_to_nan: bool = True) -> np.ndarray:
    """Read a PFM file (either byte order): float32 ``[H,W]`` (``Pf``) or ``[H,W,3]`` (``PF``),
    rows top-to-bottom. With ``invalid_to_nan`` every non-finite value becomes NaN."""
    path = Path(path)
    if not path.is_file():
        raise PfmError(f"{path}: PFM file not found")
    data = path.read_bytes()
    kind, pos = _header_line(data, 0, path)
    if kind not in ("Pf", "PF"):
        raise PfmError(f"{path}: not a PFM file (header {kind[:8]!r}, expected 'Pf' or 'PF')")
    dims, pos = _header_line(data, pos, path)
    scale_text, pos = _header_line(data, pos, path)
    try:
        width, height = (int(v) for v in dims.split())
        scale = float(scale_text)
    except ValueError:
        raise PfmError(f"{path}: bad PFM header ({dims!r}, {scale_text!r})") from None
    channels = 3 if kind == "PF" else 1
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    count = width * height * channels
    if len(data) - pos < count * 4:
        raise PfmError(f"{path}: PFM data truncated ({len(data) - pos} bytes for {width}x{height}x{channels})")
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
        raise ValueError(f"write_pfm: need [H,W] or [H,W,3], got shape {image.shape}")
    image = np.where(np.isnan(image), np.float32(np.inf), image)
    kind = "PF" if image.ndim == 3 else "Pf"
    height, width = image.shape[:2]
    dtype = np.dtype("<f4") if little_endian else np.dtype(">f4")
    header = f"{kind}\n{width} {height}\n{-1.0 if little_endian else 1.0}\n".encode("ascii")
    Path(path).write_bytes(header + image[::-1].astype(dtype).tobytes())
