"""Read a capture's image folder: sorted JPG/PNG files, bad files skipped and counted.

Images keep their file names; a downscale factor K divides width and height (area averaging,
rounded down to whole pixels). ``--max-images M`` keeps M evenly spaced images of the sorted
list. Images are stored upright (EXIF orientation applied); files needing no change are copied
byte for byte.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from factory.errors import FactoryError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
MIN_IMAGES = 3
JPEG_QUALITY = 95


@dataclass
class ImageFolder:
    """The usable images of a folder and what was skipped (file names)."""
    paths: list[Path]
    not_images: list[str] = field(default_factory=list)
    corrupt: list[str] = field(default_factory=list)

    def warnings(self) -> list[str]:
        out = []
        if self.not_images:
            out.append(f"skipped {len(self.not_images)} non-image file(s) ({_names(self.not_images)}); "
                       f"only {'/'.join(IMAGE_SUFFIXES)} are read")
        if self.corrupt:
            out.append(f"skipped {len(self.corrupt)} corrupt image(s) ({_names(self.corrupt)})")
        return out


def _names(names: list[str], shown: int = 3) -> str:
    return ", ".join(names[:shown]) + (f", +{len(names) - shown} more" if len(names) > shown else "")


def check_max_images(m: int | None) -> int | None:
    if m is not None and m < MIN_IMAGES:
        raise FactoryError(f"--max-images {m}: must be at least {MIN_IMAGES}")
    return m


def check_downscale(k: int) -> int:
    if k < 1:
        raise FactoryError(f"--downscale {k}: must be a whole number >= 1")
    return k


def evenly_spaced(n: int, m: int | None) -> list[int]:
    """Indices of m evenly spaced items out of n (all of them when m is None or >= n)."""
    check_max_images(m)
    if m is None or m >= n:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, m)})


def read_image(path: Path) -> np.ndarray | None:
    """uint8 [H,W,3] RGB, or None when the file does not decode or is a truncated JPEG."""
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:
        return None
    if path.suffix.lower() in (".jpg", ".jpeg") and b"\xff\xd9" not in data[-4096:].tobytes():
        return None                                    # no end-of-image marker: truncated
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:
        return None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_image(path: Path, rgb: np.ndarray) -> None:
    """Write uint8 [H,W,3] RGB; the format follows the suffix (JPEG at quality 95)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
        raise FactoryError(f"{path}: cannot write image (disk full or folder not writable?)")


def store_image(rgb: np.ndarray, dst: Path, source: Path | None = None) -> None:
    """Write uint8 [H,W,3] RGB to dst; a byte copy of source when rgb is exactly the pixels
    stored in it (not EXIF-rotated, same format), so unchanged JPEGs are not re-encoded."""
    if source is not None and source.suffix.lower() == dst.suffix.lower():
        raw = cv2.imread(str(source), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if raw is not None and raw.shape == rgb.shape and np.array_equal(raw[..., ::-1], rgb):
            shutil.copyfile(source, dst)
            return
    write_image(dst, rgb)


def downscale_image(rgb: np.ndarray, factor: int) -> np.ndarray:
    """Divide width and height by factor (rounded down) with area averaging."""
    if factor == 1:
        return rgb
    h, w = rgb.shape[:2]
    size = (max(1, w // factor), max(1, h // factor))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def scan_folder(folder: Path, max_images: int | None = None) -> ImageFolder:
    """The sorted decodable images of folder (evenly thinned to max_images)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FactoryError(f"{folder}: not a folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        raise FactoryError(f"{folder}: empty folder; put the capture's JPG/PNG images in it")
    candidates = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES]
    result = ImageFolder(paths=[], not_images=[p.name for p in files if p.suffix.lower() not in IMAGE_SUFFIXES])
    if not candidates:
        raise FactoryError(f"{folder}: no JPG/PNG images among its {len(files)} file(s)")
    for p in candidates:
        if read_image(p) is None:
            result.corrupt.append(p.name)
        else:
            result.paths.append(p)
    if len(result.paths) < MIN_IMAGES:
        skipped = f" ({len(result.corrupt)} corrupt skipped)" if result.corrupt else ""
        raise FactoryError(f"{folder}: {len(result.paths)} usable image(s){skipped}; "
                           f"at least {MIN_IMAGES} views of the scene are needed")
    result.paths = [result.paths[i] for i in evenly_spaced(len(result.paths), max_images)]
    return result


def copy_images(paths: list[Path], out_dir: Path, downscale: int = 1) -> list[str]:
    """Write paths into out_dir under their own names (downscaled); returns the names."""
    check_downscale(downscale)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for p in paths:
        store_image(downscale_image(read_image(p), downscale), out_dir / p.name, p)
        names.append(p.name)
    return names
