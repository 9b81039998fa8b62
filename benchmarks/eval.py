"""SGBM baseline figures on the real pairs of ../shared/data; prints one JSON line.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/eval.py`` (about 15 s on one core).
Figures: bad-2 / EPE (All and Noc, means over images) on the 35 legacy Middlebury pairs,
Teddy-H (2014 format, 900 x 750) and scikit-image's Motorcycle, with the seconds per image
of each (SGBM with left-right check and hole filling, OpenCV threads as configured).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import cv2

# Run as a script, this folder comes first on sys.path and its learner.py would shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learner.datasets import open_dataset  # noqa: E402
from learner.evaluate import evaluate, sgbm_predictor  # noqa: E402

DATA = Path(os.environ.get("NSF_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def summary(result: dict) -> dict:
    noc = result["noc"]
    return {"n": result["n_images"], "bad2_all": round(result["all"]["bad2"], 3),
            "epe_all": round(result["all"]["epe"], 4),
            "bad2_noc": None if noc is None else round(noc["bad2"], 3),
            "epe_noc": None if noc is None else round(noc["epe"], 4),
            "s_per_image": round(result["seconds_per_image"], 4)}


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()     # --help; no options
    sets = {"legacy": f"middlebury-legacy:{DATA / 'stereo' / 'middlebury-2001-2006'}",
            "teddy_h": f"middlebury:{DATA / 'stereo' / 'middlebury-2014-teddy-H'}",
            "motorcycle": "motorcycle"}
    figures = {"benchmark": "eval-sgbm", "cv2": cv2.__version__, "cv2_threads": cv2.getNumThreads(),
               "cpu": platform.processor() or platform.machine()}
    for key, spec in sets.items():
        figures[key] = summary(evaluate(sgbm_predictor(), open_dataset(spec), threshold=2.0, name=spec, method="sgbm"))
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
