"""Where a network loses to SGBM: bad-2 at depth edges (and the thin structures they bound)
against the rest of the image, per setting, on the shared sets; one JSON line per (dataset,
setting) on stdout, a markdown table on stderr.

Pixels are split by the ground truth: the edge band is every valid pixel within `--band` px of
a depth discontinuity (a GT disparity step of more than `--step` px to a 4-neighbour), the
interior the rest. Per setting: bad-2 (%) in the band, in the interior, and over All, pooled
over the set's pixels (not a mean of images, so large images weigh more), and the share of all
bad-2 pixels that lie in the band. Settings:
- `sgbm`: OpenCV SGBM at full size (nsf eval --method sgbm);
- `MODEL@auto/N`: the checkpoint at `nsf eval`'s auto scale with N GRU iterations (its defaults:
  the preset's test iterations), `MODEL@S/N` at a fixed input scale S (1.5: an upsampled input,
  so the network's 1/4-resolution output lands finer on the image);
- `oracle-1/K`: the ground truth itself brought to 1/K resolution (area) and back (bilinear,
  values times K): what an output grid 1/K of the input costs a perfect network that upsamples
  bilinearly (RAFT-Stereo's learned convex upsampling can do better than this).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/edges.py [--model ns-tiny] \\
        [--settings sgbm,MODEL@auto/12,MODEL@auto/32,MODEL@1/12,MODEL@1.5/12,oracle-1/4] [--limit N]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.recipe_data import DATASETS  # noqa: E402 - the recipe table's three sets
from learner.autoscale import auto_scale_for  # noqa: E402
from learner.datasets import open_dataset  # noqa: E402
from learner.evaluate import make_predictor, predict_resized  # noqa: E402
from learner.metrics import match_size  # noqa: E402
from learner.models import checkpoint_info  # noqa: E402
from nsf.modelref import resolve_model  # noqa: E402

SETTINGS = "sgbm,MODEL@auto/12,MODEL@auto/32,MODEL@1/12,MODEL@1.5/12,oracle-1/4"


def edge_band(gt: np.ndarray, step: float, band: int) -> np.ndarray:
    """bool [H,W]: valid pixels within `band` px of a GT disparity step larger than `step` px."""
    valid = np.isfinite(gt) & (gt > 0)
    d = np.where(valid, gt, 0.0).astype(np.float32)
    jump = np.zeros(gt.shape, bool)
    for axis in (0, 1):
        diff = np.abs(np.diff(d, axis=axis)) > step
        both = np.take(valid, range(1, gt.shape[axis]), axis=axis) & np.take(valid, range(gt.shape[axis] - 1), axis=axis)
        diff &= both
        if axis == 0:
            jump[1:] |= diff
            jump[:-1] |= diff
        else:
            jump[:, 1:] |= diff
            jump[:, :-1] |= diff
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * band + 1, 2 * band + 1))
    return cv2.dilate(jump.astype(np.uint8), kernel).astype(bool) & valid


def oracle(gt: np.ndarray, k: int) -> np.ndarray:
    """The GT at 1/k resolution (area over its valid pixels) and back (bilinear, values times k)."""
    valid = np.isfinite(gt) & (gt > 0)
    h, w = gt.shape
    size = (max(1, w // k), max(1, h // k))
    total = cv2.resize(np.where(valid, gt, 0).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    weight = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    small = np.where(weight > 0, total / np.maximum(weight, 1e-6), 0) / k     # disparities of the small grid
    return match_size(small, (h, w))


class Tally:
    """Pooled pixel counts of one (dataset, setting)."""

    def __init__(self) -> None:
        self.counts = dict.fromkeys(("band", "band_bad", "inside", "inside_bad"), 0)

    def add(self, pred: np.ndarray, gt: np.ndarray, band: np.ndarray) -> None:
        valid = np.isfinite(gt) & (gt > 0)
        bad = valid & (np.abs(np.nan_to_num(pred) - np.nan_to_num(gt)) > 2.0)
        inside = valid & ~band
        self.counts["band"] += int(band.sum())
        self.counts["band_bad"] += int((bad & band).sum())
        self.counts["inside"] += int(inside.sum())
        self.counts["inside_bad"] += int((bad & inside).sum())

    def figures(self) -> dict:
        c = self.counts
        bad = c["band_bad"] + c["inside_bad"]
        return {"band_bad2": round(100 * c["band_bad"] / max(c["band"], 1), 2),
                "interior_bad2": round(100 * c["inside_bad"] / max(c["inside"], 1), 2),
                "all_bad2": round(100 * bad / max(c["band"] + c["inside"], 1), 2),
                "band_share_of_pixels": round(100 * c["band"] / max(c["band"] + c["inside"], 1), 2),
                "band_share_of_bad2": round(100 * c["band_bad"] / max(bad, 1), 2)}


def predictor(setting: str, model: Path):
    """(predict(sample) -> disparity at the GT's size) of one setting."""
    if setting.startswith("oracle-1/"):
        k = int(setting.split("/")[1])
        return lambda sample: oracle(sample.gt, k)
    if setting == "sgbm":
        predict, _ = make_predictor(method="sgbm")
        return lambda sample: predict(sample.left, sample.right, sample.ndisp)
    scale_text, iters = setting.split("@", 1)[1].split("/")
    predict, _ = make_predictor(model_path=model, iters=int(iters), device="cpu")
    scale = auto_scale_for(None, checkpoint_info(model)) if scale_text == "auto" else float(scale_text)
    return lambda sample: predict_resized(predict, scale, sample.left, sample.right, sample.ndisp)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="ns-tiny", help="a checkpoint, run folder or shipped model's name")
    parser.add_argument("--settings", default=SETTINGS, help="comma-separated (module docstring)")
    parser.add_argument("--step", type=float, default=1.0, help="GT disparity step (px) that counts as an edge")
    parser.add_argument("--band", type=int, default=2, help="half width (px) of the band around an edge")
    parser.add_argument("--limit", type=int, default=0, help="first N pairs of each set (0: all)")
    args = parser.parse_args()
    model = resolve_model(args.model, ROOT / "nsf-workspace")
    settings = [s.replace("MODEL", args.model) for s in args.settings.split(",") if s]
    rows = []
    for name, spec in DATASETS.items():
        samples = open_dataset(spec)[:args.limit or None]
        bands = [edge_band(s.gt, args.step, args.band) for s in samples]
        for setting in settings:
            predict, tally = predictor(setting, model), Tally()
            for sample, band in zip(samples, bands):
                tally.add(match_size(predict(sample), sample.gt.shape), sample.gt, band)
            rows.append({"dataset": name, "setting": setting, "pairs": len(samples), **tally.figures(),
                         "load": [round(v, 2) for v in os.getloadavg()]})
            print(json.dumps(rows[-1]), flush=True)
    head = "| dataset | setting | band bad-2 % | interior bad-2 % | All bad-2 % | band share of bad-2 % |"
    lines = [head, "|---|---|---:|---:|---:|---:|"]
    lines += [f"| {r['dataset']} | {r['setting']} | {r['band_bad2']:.1f} | {r['interior_bad2']:.1f} | "
              f"{r['all_bad2']:.1f} | {r['band_share_of_bad2']:.0f} |" for r in rows]
    print("\n".join(lines), file=sys.stderr)


if __name__ == "__main__":
    main()
