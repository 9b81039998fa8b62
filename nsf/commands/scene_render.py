"""`nsf scene render`: render a fixed dataset of stereo triplets to files (the paper's offline mode).

Layout under DIR (NNNNNN numbers the triplets of DIR, across scenes and runs)::

    DIR/<scene>/<baseline>/{left,center,right}/NNNNNN.png   uint8 RGB
    DIR/<scene>/<baseline>/disparity/NNNNNN.png             16-bit, value = round(d * 64), the paper's format
                                                            (0 = unknown, also for d > 1023.98 px)
    DIR/<scene>/<baseline>/disparity/NNNNNN.pfm             float32 d (pixels)
    DIR/<scene>/<baseline>/ao/NNNNNN.png                    16-bit, value = round(AO * 65535)
    DIR/index.csv   left,center,right,disparity,ao,baseline,fx,scene,disparity_scale (paths
                    relative to DIR; disparity = the 16-bit PNG, its .pfm sits beside it;
                    disparity_scale = 64, the PNG's value per pixel of disparity)

<baseline> is the baseline in scene units (``0.5``) in paper mode; in disparity-targeted mode
every triplet has its own baseline, so the folder is named after the target range
(``d2-60``) and index.csv holds each baseline. A second run into the same DIR appends.
``nsf eval --dataset render:DIR`` reads the set back as (center, right) pairs at the scale
index.csv declares (``nsf predict --png16`` writes KITTI's 256 by default instead).
"""
from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from common.pfm import write_pfm
from common.record import NAMES, VIEWS
from factory.errors import FactoryError

HELP = "render a fixed dataset of stereo triplets to files (the paper's offline mode)"
INDEX_COLUMNS = [*NAMES, "baseline", "fx", "scene", "disparity_scale"]  # a file per record array, then meta
DISPARITY_PNG_SCALE = 64.0
AO_PNG_SCALE = 65535.0


def add_arguments(parser) -> None:
    parser.add_argument("name", help="scene name (WORKSPACE/scenes/NAME)")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder DIR: PNG views, disparity as 16-bit PNG = d x 64 (the paper's "
                             "format; index.csv's disparity_scale column says so) and PFM, AO x 65535")
    parser.add_argument("--count", type=int, required=True, help="number of triplets to render")
    parser.add_argument("--config", default="default",
                        help="triplet config preset or YAML path (default: configs/triplets-default.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. --set baseline_mode=paper (repeatable)")
    parser.add_argument("--renderer", choices=["nerf", "exact"], default="nerf",
                        help="nerf = the scene's fitted NeRF; exact = ray caster of a procedural scene")
    parser.add_argument("--device", default="cpu", help="torch device of the NeRF (cpu, cuda)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")


def _folder(record: dict, config) -> str:
    if config.baseline_mode == "paper":
        return f"{record['meta']['baseline']:g}"
    lo, hi = config.disparity_range
    return f"d{lo:g}-{hi:g}"


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise FactoryError(f"{path}: could not write PNG (disk full or no permission?)")


def write_triplet(out: Path, number: int, record: dict, config) -> list:
    """Write one record's files under ``out`` -> its index.csv row."""
    base = Path(record["meta"]["scene"]) / _folder(record, config)
    stem = f"{number:06d}"
    rel = {key: base / key / f"{stem}.png" for key in NAMES}
    for key in VIEWS:
        _write_png(out / rel[key], record[key])
    disparity = record["disparity"]
    values = np.round(np.nan_to_num(disparity) * DISPARITY_PNG_SCALE)
    # Disparities the 16 bits cannot hold (> 65535 / 64 px) are stored as 0 = unknown, not clipped.
    _write_png(out / rel["disparity"], np.where((values > 0) & (values <= 65535), values, 0).astype(np.uint16))
    write_pfm(out / rel["disparity"].with_suffix(".pfm"), disparity)
    ao = record["ao"].astype(np.float32)
    _write_png(out / rel["ao"], np.clip(np.round(ao * AO_PNG_SCALE), 0, 65535).astype(np.uint16))
    return [rel[k].as_posix() for k in NAMES] + [
        f"{record['meta']['baseline']:.6g}", f"{record['meta']['K'][0][0]:.6g}", record["meta"]["scene"],
        f"{DISPARITY_PNG_SCALE:g}"]


def _existing_rows(index: Path) -> int:
    """Rows already in DIR/index.csv (0 when absent); a foreign header is an error."""
    if not index.exists():
        return 0
    with index.open(newline="") as f:
        rows = list(csv.reader(f))
    if rows and rows[0] == INDEX_COLUMNS[:-1]:
        raise FactoryError(f"{index}: written by an older nsf scene render (no disparity_scale column); "
                           "choose another --out")
    if not rows or rows[0] != INDEX_COLUMNS:
        raise FactoryError(f"{index}: not an index written by `nsf scene render` (header "
                           f"{rows[0] if rows else 'empty'}); choose another --out")
    return len(rows) - 1


def run(args) -> int:
    from nsf.outputs import check_output
    check_output(args.out, "--out", folder=True)
    from common.progress import Progress
    from factory.triplets.config import TripletConfig
    from factory.triplets.worker import SceneWorker
    from nsf.config import load, resolve_preset

    if args.count < 1:
        raise FactoryError(f"--count {args.count}: must be at least 1")
    config = load(TripletConfig, resolve_preset(args.config, "triplets", "--config"), args.overrides)
    scene_root = Path(args.workspace) / "scenes" / args.name
    out = Path(args.out)
    index = out / "index.csv"
    start = _existing_rows(index)
    # Seeded by (seed, rows already written), so appending to DIR renders new triplets.
    seed = int(np.random.SeedSequence([args.seed, start]).generate_state(1)[0])
    worker = SceneWorker(scene_root, config, device=args.device, seed=seed, renderer=args.renderer)
    out.mkdir(parents=True, exist_ok=True)
    with index.open("a", newline="") as f:
        writer = csv.writer(f)
        if start == 0:
            writer.writerow(INDEX_COLUMNS)
        bar = Progress(f"render {args.name}", args.count, "triplet")
        for number in bar.iterate(range(start, start + args.count)):
            writer.writerow(write_triplet(out, number, worker.next_triplet(), config))
            f.flush()
            if worker.rejected:
                bar.set(rejected=sum(worker.rejected.values()))
    stats = worker.stats()
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(stats["rejected"].items())) or "none"
    print(f"{args.count} triplets of {args.name} in {out} ({stats['seconds_per_triplet']:.2f} s each; "
          f"rejected: {rejected}); index: {index}")
    return 0
