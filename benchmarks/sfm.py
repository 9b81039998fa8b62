"""SfM benchmark: pose fountain-P11 (11 photos) and fox (all 67 frames) from their images alone.

Prints one JSON line: per capture the wall-clock seconds of `nsf scene add`'s SfM path
(feature extraction, matching, mapping, undistortion, scene.json), registered/total images,
mean reprojection error, and for fountain-P11 the pose errors against its ground truth.

    .venv/bin/python benchmarks/sfm.py [--data ../shared/data] [--threads N]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from factory.scenes.align import camera_extent, from_camera_to_world, pose_errors  # noqa: E402
from factory.scenes.capture import SfmConfig, pose_image_folder  # noqa: E402


def _fountain_errors(scene, folder: Path) -> dict:
    cams = {c["image"].split("/")[-1]: c for c in json.loads((folder / "cameras.json").read_text())["cameras"]}
    gt = [cams[f.source_name] for f in scene.frames]
    ref = from_camera_to_world(np.array([c["R_cam_to_world"] for c in gt]), np.array([c["C"] for c in gt]))
    centre, rot, _ = pose_errors(scene.poses, ref)
    return {"median_centre_error_of_extent": float(np.median(centre) / camera_extent(ref)),
            "median_rotation_error_deg": float(np.median(rot))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--threads", type=int, default=-1, help="COLMAP threads (-1: all cores)")
    args = parser.parse_args()
    config = SfmConfig(num_threads=args.threads)
    out = {"benchmark": "sfm"}
    for key, folder in (("fountain-P11", args.data / "scenes" / "fountain-P11"), ("fox", args.data / "scenes" / "fox")):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            scene, _ = pose_image_folder(folder / "images", Path(tmp) / "scene", key, Path(tmp) / "work", config=config)
            entry = {"seconds": round(time.perf_counter() - start, 2), "registered": scene.sfm["registered"],
                     "total": scene.sfm["total"], "reprojection_error_px": round(scene.sfm["reprojection_error_px"], 3)}
            if key == "fountain-P11":
                entry.update(_fountain_errors(scene, folder))
            out[key] = entry
    print(json.dumps(out))


if __name__ == "__main__":
    main()
