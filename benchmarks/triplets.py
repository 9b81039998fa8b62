"""Triplets benchmark: distinct accepted triplets per CPU-second from fitted NeRFs, one JSON line.

For each fitted scene (WORKSPACE/scenes/NAME with fit.json status "done"; opened read-only) and
each setting, a SceneWorker at configs/job-real.yaml's triplet settings (its 224x112 buffer size,
disparity range, AO and photometric gates) hands out accepted triplets for --seconds CPU
seconds (time.process_time of the next_triplet calls only, one torch thread, so load from other
processes counts less), the settings taking turns in slices of --slice CPU seconds. A setting is
``ROWS`` (TripletConfig.row_views) or ``ROWS/S`` (also the NeRF's render.render_samples = S
samples per ray instead of its fitting count). Per scene and setting: accepted triplets, CPU
seconds, triplets per CPU-second, rejections by reason, quantiles (10/50/90 %) of the accepted
labels' warp ratio (factory.triplets.gates.warp_ratio) and median disparity (px, AO-confident
pixels), how many accepted triplets share their center image (pose and K) with another one
(0 expected: a row's cuts are centred on different views), and
how many have a side camera beyond max_reach of the capture's cameras (the sampled pose's own
triplet may, as a single triplet's capped baseline may). "ratio": each setting's triplets per
CPU-second over the first setting's, pooled over the scenes (total accepted / total CPU
seconds), and per scene; a scene where a worker gave up (max_attempts rejections in a row: a
NeRF whose labels fail the gates) shows its error and is left out of the ratios.

Usage: python benchmarks/triplets.py --workspace WS [--scenes a,b] [--settings 3,9,9/48]
                                     [--seconds 30] [--slice 5] [--seed 0]
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from factory.errors import FactoryError  # noqa: E402
from factory.triplets.gates import warp_ratio  # noqa: E402
from factory.triplets.rows import within_reach  # noqa: E402
from factory.triplets.worker import SceneWorker  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402

JOB_REAL = ROOT / "configs" / "job-real.yaml"


def fitted_scenes(workspace: Path) -> list[str]:
    """Names of the scenes under workspace/scenes whose fit.json says "done"."""
    names = []
    for fit in sorted((workspace / "scenes").glob("*/fit.json")):
        if json.loads(fit.read_text()).get("status") == "done":
            names.append(fit.parent.name)
    return names


def parse_setting(text: str) -> tuple[int, int]:
    """"ROWS" or "ROWS/SAMPLES" -> (row_views, render_samples; 0 = the NeRF's own)."""
    rows, _, samples = text.partition("/")
    return int(rows), int(samples or 0)


def quantiles(values: list[float]) -> list[float] | None:
    values = [v for v in values if np.isfinite(v)]
    return [round(float(q), 3) for q in np.quantile(values, [0.1, 0.5, 0.9])] if values else None


def side_outside_reach(record: dict, centers: np.ndarray, max_reach: float) -> bool:
    """Whether a side camera of the record (its center moved by -+b along the camera's x axis)
    lies beyond max_reach camera spacings of every training camera."""
    pose = np.asarray(record["meta"]["pose"])
    R, b = pose[:, :3], record["meta"]["baseline"]
    center = -R.T @ pose[:, 3]
    sides = np.stack([center - b * R[0], center + b * R[0]])
    return not within_reach(sides, centers, max_reach).all()


class Run:
    """One scene at one setting: its worker, CPU seconds and what it accepted."""

    def __init__(self, root: Path, config, setting: str, seed: int) -> None:
        rows, samples = parse_setting(setting)
        self.config = dataclasses.replace(config, row_views=rows)
        self.worker = SceneWorker(root, self.config, seed=seed)
        if samples:
            self.worker.renderer.model.config.render.render_samples = samples
        self.cpu = 0.0
        self.ratios, self.medians, self.poses = [], [], Counter()
        self.outside = 0
        self.error: str | None = None          # a worker that gave up (FactoryError): its scene is left out of the ratio
        self.centers = np.stack([f.camera_center for f in self.worker.scene.frames])

    def run(self, seconds: float) -> None:
        """Hand out triplets for `seconds` CPU seconds (the last call may overrun)."""
        until = self.cpu + seconds
        while self.cpu < until and self.error is None:
            start = time.process_time()
            try:
                record = self.worker.next_triplet()
            except FactoryError as e:
                self.error = str(e)
                return
            finally:
                self.cpu += time.process_time() - start
            self.ratios.append(warp_ratio(record, self.config.ao_threshold))
            confident = record["ao"].astype(np.float32) >= self.config.ao_threshold
            self.medians.append(float(np.median(record["disparity"][confident])) if confident.any() else float("nan"))
            self.poses[json.dumps([record["meta"]["pose"], record["meta"]["K"]])] += 1   # one center image
            self.outside += side_outside_reach(record, self.centers, self.config.max_reach)

    def figures(self) -> dict:
        stats = self.worker.stats()
        if self.error:
            return {"error": self.error, "accepted": stats["rendered"], "rejected": stats["rejected"]}
        return {"accepted": stats["rendered"], "cpu_seconds": round(self.cpu, 2),
                "per_cpu_second": round(stats["rendered"] / self.cpu, 3), "rejected": stats["rejected"],
                "warp_ratio_q10_50_90": quantiles(self.ratios), "median_disparity_q10_50_90": quantiles(self.medians),
                "shared_centers": sum(n for n in self.poses.values() if n > 1), "side_beyond_reach": self.outside}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--scenes", default="", help="comma-separated names (default: every fitted scene)")
    parser.add_argument("--settings", default="3,9", help="ROWS or ROWS/SAMPLES, comma-separated; the first is the baseline")
    parser.add_argument("--seconds", type=float, default=30.0, help="CPU seconds per scene and setting")
    parser.add_argument("--slice", type=float, default=5.0, help="CPU seconds a setting runs before the next one's turn")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    scenes = [s for s in args.scenes.split(",") if s] or fitted_scenes(args.workspace)
    settings = [s for s in args.settings.split(",") if s]
    with tempfile.TemporaryDirectory() as tmp:
        config = load_job(JOB_REAL, tmp).workers.triplets
    result = {"job": str(JOB_REAL.relative_to(ROOT)), "size": f"{config.width}x{config.height}",
              "settings": settings, "seconds": args.seconds, "threads": torch.get_num_threads(),
              "load_before": [round(x, 2) for x in os.getloadavg()], "scenes": {}}
    totals = {s: [0, 0.0] for s in settings}
    for name in scenes:
        runs = {s: Run(args.workspace / "scenes" / name, config, s, args.seed) for s in settings}
        for _ in range(max(1, round(args.seconds / args.slice))):
            for run in runs.values():
                run.run(args.slice)
        result["scenes"][name] = {s: run.figures() for s, run in runs.items()}
        if any(run.error for run in runs.values()):
            continue
        for s, run in runs.items():
            totals[s][0] += run.worker.rendered
            totals[s][1] += run.cpu
    base = settings[0]
    per = {s: n / cpu for s, (n, cpu) in totals.items()}
    result["ratio"] = {s: round(per[s] / per[base], 2) for s in settings}
    result["ratio_per_scene"] = {name: {s: round(f[s]["per_cpu_second"] / f[base]["per_cpu_second"], 2) for s in settings}
                                 for name, f in result["scenes"].items() if not any("error" in f[s] for s in settings)}
    result["load_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
