"""Readers for real stereo sets with ground truth, named on the command line as ``KIND:PATH``.

Every reader returns :class:`StereoSample` objects in one convention: left/right uint8 RGB
``[H,W,3]`` of a rectified pair, ``gt`` float32 ``[H,W]`` left-view disparity in pixels
(right x = left x - d) with NaN where unknown, ``noc`` a bool ``[H,W]`` mask of non-occluded
pixels (None when the set has none), ``ndisp`` the search range from calibration (None when
unknown).

Kinds:
- ``middlebury:DIR`` — Middlebury 2014 / MiddEval3 layout (``im0.png``, ``im1.png``,
  ``disp0GT.pfm`` or ``disp0.pfm``, optional ``mask0nocc.png`` with 255 = non-occluded,
  optional ``calib.txt`` with ``ndisp``). DIR is a MiddEval3 root holding
  ``trainingF/H/Q`` (``res`` picks one), one split folder of scenes, or one scene folder.
- ``middlebury-legacy:MANIFEST_OR_DIR`` — the pairs of a ``manifest.json`` list
  (``disparity = value / gt_scale`` in the entry's ``gt_format``, one of :data:`GT_FORMATS`;
  without ``gt_format`` the 2001–2006 sets' 8-bit grey ``gray8``; ``invalid`` = the stored
  value meaning unknown, a number or ``"inf"``). A file that does not hold its declared
  format, or a format not listed, is refused. Noc: Tsukuba's
  ``nonocc.png`` (white); for the scenes with right-view GT (``gt_right``) a pixel is
  non-occluded when the right GT at its match ``x - d`` agrees within
  ``LEGACY_NOC_TOLERANCE`` px (an occluded pixel lands on a nearer surface, so the right GT
  there is larger); scenes with neither get None.
- ``kitti2012:DIR`` / ``kitti2015:DIR`` — ``training/`` (or DIR itself) with
  ``colored_0|1`` + ``disp_occ``/``disp_noc`` (2012) or ``image_2|3`` + ``disp_occ_0``/
  ``disp_noc_0`` (2015), frame ``_10``; 16-bit PNG / 256, 0 = invalid; All = disp_occ,
  Noc = pixels valid in disp_noc.
- ``eth3d:DIR`` — ETH3D two-view scenes (``im0.png``, ``im1.png``, ``disp0GT.pfm``,
  ``mask0nocc.png``); the GT may also sit in a sibling ``two_view_training_gt/<scene>``.
- ``motorcycle`` — the Middlebury 2014 Motorcycle pair bundled with scikit-image (quarter
  size, 741 x 500; +inf = unknown), offline.
- ``folder:DIR`` — ``left/``, ``right/``, ``gt/`` with matching file stems; GT as ``.pfm``,
  ``.npy`` or 16-bit ``.png`` = value / the ``gt_scale`` that ``DIR/gt.json`` declares
  (``{"gt_scale": 256}``; PNG GT without it is refused); optional ``noc/`` masks (non-zero =
  non-occluded).
- ``render:DIR`` — a set written by ``nsf scene render``: each ``index.csv`` row is one pair
  (center, right) with the center's 16-bit disparity PNG = value / the row's
  ``disparity_scale``; an index without that column is refused.
"""
from __future__ import annotations

import csv
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from common.pfm import read_pfm
from learner.errors import LearnerError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")
LEGACY_NOC_TOLERANCE = 1.0  # pixels; the legacy GT is quantised to 1/gt_scale px
# GT file formats a manifest may declare (``gt_format``); disparity = stored value / gt_scale.
GT_FORMATS = {"gray8": "8-bit one-channel image", "png16": "16-bit one-channel PNG",
              "pfm": "one-channel float PFM", "npy": "2-D NumPy array"}
FLOAT_FORMATS = ("pfm", "npy")          # values already in pixels: gt_scale defaults to 1
LEGACY_GT_FORMAT = "gray8"              # the 2001–2006 manifests predate gt_format
SUFFIX_FORMATS = {".pfm": "pfm", ".npy": "npy", ".png": "png16"}
KITTI_PNG_SCALE = 256.0                 # KITTI devkit: disparity = value / 256, 0 = invalid
FOLDER_DECLARATION = "gt.json"          # folder:DIR's {"gt_scale": S} for 16-bit PNG GT


@dataclass
class StereoSample:
    """One rectified pair with left-view ground truth (see the module docstring)."""

    name: str
    left: np.ndarray            # uint8 [H,W,3] RGB
    right: np.ndarray           # uint8 [H,W,3] RGB
    gt: np.ndarray              # float32 [H,W] pixels, NaN = unknown
    noc: np.ndarray | None      # bool [H,W] non-occluded, or None
    ndisp: int | None           # disparity search range from calibration, or None


def read_image(path: Path) -> np.ndarray:
    """uint8 RGB [H,W,3]; grey images are repeated over three channels."""
    if not path.is_file():
        raise LearnerError(f"{path}: image file not found")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise LearnerError(f"{path}: not a readable image")
    if image.dtype == np.uint16:
        image = (image // 257).astype(np.uint8)
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    return np.ascontiguousarray(image[:, :, 2::-1])  # BGR(A) -> RGB


def _stored_values(path: Path, gt_format: str) -> np.ndarray:
    """The raw [H,W] array of a GT file, checked to hold ``gt_format`` (never converted)."""
    if gt_format == "pfm":
        values = read_pfm(path, invalid_to_nan=False)
    elif gt_format == "npy":
        try:
            values = np.load(path, allow_pickle=False)
        except (ValueError, OSError):
            raise LearnerError(f"{path}: not a NumPy .npy array (declared gt_format npy)") from None
    else:
        values = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if values is None:
            raise LearnerError(f"{path}: ground-truth image unreadable")
        expected = np.uint8 if gt_format == "gray8" else np.uint16
        if values.dtype != expected:
            raise LearnerError(f"{path}: gt_format {gt_format} ({GT_FORMATS[gt_format]}) does not match the "
                               f"file, which holds {values.dtype} values; declare the format the file has")
    if values.ndim != 2:
        raise LearnerError(f"{path}: ground truth must be one channel, got shape {values.shape}")
    return values


def read_gt(path: Path, gt_format: str, gt_scale: float | None, invalid: float | str = 0) -> np.ndarray:
    """A GT file in its declared format -> float32 [H,W] pixels = stored value / ``gt_scale``.

    NaN marks unknown: the stored value ``invalid`` (a number, or ``"inf"``), and in every
    format values <= 0 and non-finite ones. Refused: a format outside :data:`GT_FORMATS`, a
    file that does not hold the declared one, and an integer format without a declared
    ``gt_scale`` (None; the float formats' values are pixels already, scale 1).
    """
    if gt_format not in GT_FORMATS:
        raise LearnerError(f"{path}: unknown gt_format {gt_format!r}; declare one of {', '.join(GT_FORMATS)}")
    if gt_scale is None and gt_format in FLOAT_FORMATS:
        gt_scale = 1.0
    if gt_scale is None:
        raise LearnerError(f"{path}: {gt_format} ground truth without a declared gt_scale (disparity = value / "
                           f"gt_scale); declare it in the manifest, or for folder:DIR write {{\"gt_scale\": 256}} "
                           f"(KITTI) or 64 (nsf scene render) to DIR/{FOLDER_DECLARATION}")
    if not (isinstance(gt_scale, (int, float)) and 0 < gt_scale < float("inf")):
        raise LearnerError(f"{path}: gt_scale {gt_scale!r} must be a positive number (disparity = value / gt_scale)")
    if not (invalid == "inf" or isinstance(invalid, (int, float))):
        raise LearnerError(f"{path}: invalid {invalid!r} must be a number or \"inf\"")
    if not path.is_file():
        raise LearnerError(f"{path}: ground-truth disparity file not found")
    values = _stored_values(path, gt_format)
    disp = values.astype(np.float32) / np.float32(gt_scale)
    if invalid != "inf":
        disp[values == invalid] = np.nan
    with np.errstate(invalid="ignore"):
        disp[~(np.isfinite(disp) & (disp > 0))] = np.nan  # 0, negative and non-finite all mean unknown
    return disp


def read_disparity(path: Path, png_scale: float | None) -> np.ndarray:
    """GT file in the format its suffix names: .pfm or .npy (pixels), or 16-bit .png =
    value / ``png_scale``, the scale its dataset declares (None: none declared, refused)."""
    gt_format = SUFFIX_FORMATS.get(path.suffix.lower())
    if gt_format is None:
        raise LearnerError(f"{path}: unknown ground-truth file type; use .pfm, .npy or a 16-bit .png")
    return read_gt(path, gt_format, png_scale if gt_format == "png16" else None)


def read_mask(path: Path, threshold: int = 255) -> np.ndarray:
    """bool [H,W]: pixels of a grey mask image with value >= threshold."""
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise LearnerError(f"{path}: mask image missing or unreadable")
    return mask >= threshold


def make_sample(name: str, left: np.ndarray, right: np.ndarray, gt: np.ndarray,
                noc: np.ndarray | None = None, ndisp: int | None = None) -> StereoSample:
    """Build a sample after checking that images, GT and mask share one size."""
    shapes = {"left": left.shape[:2], "right": right.shape[:2], "gt": gt.shape[:2]}
    if noc is not None:
        shapes["noc mask"] = noc.shape[:2]
    if len(set(shapes.values())) > 1:
        listed = ", ".join(f"{k} {w}x{h}" for k, (h, w) in shapes.items())
        raise LearnerError(f"{name}: mismatched sizes ({listed}); all must match the left image")
    return StereoSample(name, left, right, gt.astype(np.float32), noc, ndisp)


def read_calib_ndisp(path: Path) -> int | None:
    """``ndisp`` from a Middlebury/ETH3D ``calib.txt``; None when the file or key is absent."""
    if not path.is_file():
        return None
    found = re.search(r"^\s*ndisp\s*=\s*(\d+)", path.read_text(), flags=re.MULTILINE)
    return int(found.group(1)) if found else None


def _middlebury_scene(folder: Path, gt_folder: Path | None = None) -> StereoSample:
    """One 2014-format scene folder (Middlebury 2014, MiddEval3, ETH3D two-view)."""
    gt_folder = gt_folder or folder
    gt_path = next((gt_folder / n for n in ("disp0GT.pfm", "disp0.pfm") if (gt_folder / n).is_file()),
                   gt_folder / "disp0GT.pfm")
    mask_path = gt_folder / "mask0nocc.png"
    noc = read_mask(mask_path) if mask_path.is_file() else None
    return make_sample(folder.name, read_image(folder / "im0.png"), read_image(folder / "im1.png"),
                       read_disparity(gt_path, None), noc, read_calib_ndisp(folder / "calib.txt"))


def _scene_folders(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and (p / "im0.png").is_file())


def read_middlebury(root: Path, res: str = "H") -> list[StereoSample]:
    """Middlebury 2014 / MiddEval3: a root with ``training<res>``, a split folder, or a scene."""
    if (root / "im0.png").is_file():
        return [_middlebury_scene(root)]
    split = root / f"training{res}"
    folders = _scene_folders(split if split.is_dir() else root)
    if not folders:
        raise LearnerError(f"{root}: no Middlebury scenes (folders with im0.png) here or in "
                           f"training{res}/; pass a MiddEval3 root, a split folder or a scene folder")
    return [_middlebury_scene(f) for f in folders]


def read_eth3d(root: Path) -> list[StereoSample]:
    """ETH3D two-view: scene folders; GT beside the images or in ``two_view_training_gt``."""
    if (root / "im0.png").is_file():
        return [_middlebury_scene(root)]
    folders = _scene_folders(root)
    if not folders:
        raise LearnerError(f"{root}: no ETH3D scenes (folders with im0.png); pass two_view_training/")
    gt_root = root.parent / "two_view_training_gt"
    return [_middlebury_scene(f, gt_root / f.name if (gt_root / f.name).is_dir() else None)
            for f in folders]


def legacy_noc(gt: np.ndarray, gt_right: np.ndarray, tolerance: float = LEGACY_NOC_TOLERANCE) -> np.ndarray:
    """bool [H,W]: left GT pixels whose match ``x - d`` has right-view GT within ``tolerance``."""
    h, w = gt.shape
    target = np.rint(np.arange(w)[None, :] - np.nan_to_num(gt, nan=0.0)).astype(np.int64)  # [H,W]
    inside = np.isfinite(gt) & (target >= 0) & (target < w)
    back = gt_right[np.arange(h)[:, None], np.clip(target, 0, w - 1)]
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(gt - back) <= tolerance)


def _entry_gt(manifest: Path, entry: dict, key: str) -> np.ndarray:
    """The GT file ``entry[key]`` in the format and scale the manifest entry declares."""
    return read_gt(manifest.parent / entry[key], entry.get("gt_format", LEGACY_GT_FORMAT),
                   entry.get("gt_scale"), entry.get("invalid", 0))


def read_middlebury_legacy(path: Path) -> list[StereoSample]:
    """The pairs listed in a ``manifest.json`` (path to it or its folder), e.g. Middlebury 2001–2006."""
    manifest = path / "manifest.json" if path.is_dir() else path
    if not manifest.is_file():
        raise LearnerError(f"{manifest}: manifest not found; pass the middlebury-2001-2006 folder "
                           "or its manifest.json")
    root = manifest.parent
    try:
        entries = json.loads(manifest.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise LearnerError(f"{manifest}: not JSON; a manifest is a list of scene objects") from None
    samples = []
    for n, entry in enumerate(entries if isinstance(entries, list) else [None]):
        missing = [k for k in ("scene", "left", "right", "gt") if not isinstance(entry, dict) or k not in entry]
        if missing:
            raise LearnerError(f"{manifest}: entry {n} lacks {', '.join(missing)}; a manifest is a list of "
                               "objects with scene, left, right, gt (and gt_format, gt_scale)")
        gt = _entry_gt(manifest, entry, "gt")
        if "masks" in entry and "nonocc" in entry["masks"]:
            noc = read_mask(root / entry["masks"]["nonocc"])
        elif "gt_right" in entry:
            noc = legacy_noc(gt, _entry_gt(manifest, entry, "gt_right"))
        else:
            noc = None
        samples.append(make_sample(entry["scene"], read_image(root / entry["left"]),
                                   read_image(root / entry["right"]), gt, noc))
    return samples


_KITTI_LAYOUT = {
    "kitti2012": ("colored_0", "colored_1", "disp_occ", "disp_noc"),
    "kitti2015": ("image_2", "image_3", "disp_occ_0", "disp_noc_0"),
}


def read_kitti(root: Path, kind: str) -> list[StereoSample]:
    """KITTI training pairs (frame ``_10``): All = disp_occ, Noc = valid pixels of disp_noc."""
    left_dir, right_dir, occ_dir, noc_dir = _KITTI_LAYOUT[kind]
    base = root / "training" if (root / "training" / left_dir).is_dir() else root
    if not (base / left_dir).is_dir():
        raise LearnerError(f"{root}: no {left_dir}/ here or in training/; pass the {kind} root")
    samples = []
    for left_path in sorted((base / left_dir).glob("*_10.png")):
        name = left_path.name
        gt = read_disparity(base / occ_dir / name, KITTI_PNG_SCALE)
        noc_path = base / noc_dir / name
        noc = np.isfinite(read_disparity(noc_path, KITTI_PNG_SCALE)) if noc_path.is_file() else None
        samples.append(make_sample(left_path.stem, read_image(left_path),
                                   read_image(base / right_dir / name), gt, noc))
    if not samples:
        raise LearnerError(f"{base / left_dir}: no *_10.png frames")
    return samples


def read_motorcycle() -> list[StereoSample]:
    """scikit-image's Middlebury 2014 Motorcycle pair (741 x 500); its +inf GT becomes NaN."""
    from skimage.data import stereo_motorcycle
    left, right, disp = stereo_motorcycle()
    gt = np.where(np.isfinite(disp) & (disp > 0), disp, np.nan).astype(np.float32)
    return [make_sample("motorcycle", left, right, gt)]


def _stems(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in suffixes}


def _folder_png_scale(root: Path) -> float | None:
    """The ``gt_scale`` that ``DIR/gt.json`` declares for 16-bit PNG GT; None without the file."""
    path = root / FOLDER_DECLARATION
    if not path.is_file():
        return None
    try:
        declared = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        declared = None
    if not isinstance(declared, dict) or "gt_scale" not in declared:
        raise LearnerError(f"{path}: expected {{\"gt_scale\": S}} (16-bit PNG disparity = value / S)")
    return declared["gt_scale"]


def read_folder(root: Path) -> list[StereoSample]:
    """Generic ``left/``, ``right/``, ``gt/`` (and optional ``noc/``) with matching stems."""
    for sub in ("left", "right", "gt"):
        if not (root / sub).is_dir():
            raise LearnerError(f"{root}: missing {sub}/ folder; folder datasets need left/, right/ and gt/")
    lefts = _stems(root / "left", IMAGE_SUFFIXES)
    rights = _stems(root / "right", IMAGE_SUFFIXES)
    gts = _stems(root / "gt", (".pfm", ".png", ".npy"))
    nocs = _stems(root / "noc", IMAGE_SUFFIXES) if (root / "noc").is_dir() else {}
    png_scale = _folder_png_scale(root)
    if not lefts:
        raise LearnerError(f"{root / 'left'}: no images")
    samples = []
    for stem, left_path in lefts.items():
        if stem not in rights:
            raise LearnerError(f"{root / 'right'}: no right image named {stem}.* for {left_path.name}")
        if stem not in gts:
            raise LearnerError(f"{root / 'gt'}: ground-truth disparity file not found for {stem} "
                               f"(expected gt/{stem}.pfm, .png or .npy)")
        noc = read_mask(nocs[stem], threshold=1) if stem in nocs else None
        samples.append(make_sample(stem, read_image(left_path), read_image(rights[stem]),
                                   read_disparity(gts[stem], png_scale), noc))
    return samples


RENDER_INDEX = "index.csv"


def read_render(root: Path) -> list[StereoSample]:
    """A set written by ``nsf scene render``: (center, right) pairs with the center's disparity
    PNG read at the ``disparity_scale`` its index row declares."""
    index = root / RENDER_INDEX
    if not index.is_file():
        raise LearnerError(f"{index}: not found; pass a folder written by nsf scene render --out")
    with index.open(newline="") as f:
        rows = list(csv.DictReader(f))
    columns = set(rows[0]) if rows else set()
    if not {"center", "right", "disparity", "scene"} <= columns:
        raise LearnerError(f"{index}: not an index written by nsf scene render, or empty")
    if "disparity_scale" not in columns:
        raise LearnerError(f"{index}: declares no disparity_scale (written by an older nsf scene render); "
                           "render the set again")
    samples = []
    for row in rows:
        try:
            scale = float(row["disparity_scale"])
        except (TypeError, ValueError):
            raise LearnerError(f"{index}: disparity_scale {row['disparity_scale']!r} of {row['center']} "
                               "is not a number") from None
        gt = read_gt(root / row["disparity"], "png16", scale)
        samples.append(make_sample(f"{row['scene']}/{Path(row['center']).stem}", read_image(root / row["center"]),
                                   read_image(root / row["right"]), gt))
    return samples


READERS: dict[str, Callable[[Path, str], list[StereoSample]]] = {
    "middlebury": read_middlebury,
    "middlebury-legacy": lambda path, res: read_middlebury_legacy(path),
    "kitti2012": lambda path, res: read_kitti(path, "kitti2012"),
    "kitti2015": lambda path, res: read_kitti(path, "kitti2015"),
    "eth3d": lambda path, res: read_eth3d(path),
    "motorcycle": lambda path, res: read_motorcycle(),
    "folder": lambda path, res: read_folder(path),
    "render": lambda path, res: read_render(path),
}
PATHLESS = {"motorcycle"}


def open_dataset(spec: str, res: str = "H") -> list[StereoSample]:
    """Read every sample of ``KIND:PATH`` (``motorcycle`` takes no path and refuses one); ``res`` in F/H/Q."""
    kind, sep, path = spec.partition(":")
    if kind not in READERS:
        raise LearnerError(f"unknown dataset kind {kind!r} in {spec!r}; use one of "
                           f"{', '.join(sorted(READERS))} as KIND:PATH")
    if res not in ("F", "H", "Q"):
        raise LearnerError(f"unknown resolution {res!r}; use F, H or Q")
    folder = Path(path).expanduser()
    if kind in PATHLESS and sep:
        raise LearnerError(f"dataset {kind} takes no path (it is built in), got {spec!r}: write {kind}, or "
                           f"middlebury:DIR for a copy of the pair in a folder of your own")
    if kind not in PATHLESS:
        if not path:
            raise LearnerError(f"dataset path missing in {spec!r}: write {kind}:PATH")
        if not folder.exists():
            raise LearnerError(f"{folder}: dataset path not found (from {spec!r})")
    return READERS[kind](folder, res)
