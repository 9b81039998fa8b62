"""Inference time per Middlebury-Q-sized pair on one thread: PyTorch against ONNX Runtime, cheaper
settings (iterations, input scale) and SGBM, all in one run; prints one JSON line.

Run: ``OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/inference.py [--model ns-tiny]``
(a few minutes on one core: an ONNX export per iterations and input size, then every setting
``--repeats`` times). The pair is scikit-image's Motorcycle (741x500, the size of MiddEval3's
trainingQ/Motorcycle). Every setting runs once untimed (ONNX Runtime plans its memory on the
first run; ``onnx`` exports its graphs then: ``onnx_first_runs_extra_seconds``), then the settings take
turns for ``--repeats`` rounds, so that a change of the machine's load falls on all of them
alike; each figure is the median of its rounds, with bad-2 All at the GT's size and the ratio to
SGBM's median (``nsf eval --method sgbm``'s predictor: left-right check and hole filling).
``onnx`` is ``--backend onnx`` (a graph per input size, cached in a temporary folder here);
``auto`` chooses the scale as ``--scale auto`` does, its coarse pass included.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this folder comes first on sys.path and its learner.py would shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cv2  # noqa: E402
import torch  # noqa: E402

from learner.autoscale import auto_scale_for  # noqa: E402
from learner.datasets import open_dataset  # noqa: E402
from learner.evaluate import model_predictor, padded_predictor, predict_resized, sgbm_predictor  # noqa: E402
from learner.metrics import image_metrics  # noqa: E402
from learner.models import load_checkpoint  # noqa: E402
from learner.onnx_backend import onnx_network  # noqa: E402
from nsf.modelref import resolve_model  # noqa: E402


def settle(predict, scale, sample) -> tuple[float, float, float]:
    """The untimed first run -> (its seconds, the factor used, bad-2 All)."""
    start = time.perf_counter()
    pred, factor = predict_resized(predict, scale, sample.left, sample.right)
    return time.perf_counter() - start, factor, round(image_metrics(pred, sample.gt)["all"]["bad2"], 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="ns-tiny", help="checkpoint or shipped model name (default ns-tiny)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per setting (default 3)")
    parser.add_argument("--iters", default="12,6,4", help="GRU iterations to time, comma-separated (default 12,6,4)")
    parser.add_argument("--scales", default="auto,1,0.75,0.5", help="input scales to time (default auto,1,0.75,0.5)")
    args = parser.parse_args()
    threads = int(os.environ.get("OMP_NUM_THREADS", "1"))
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    (sample,) = open_dataset("motorcycle")
    checkpoint = resolve_model(args.model, None)
    model, info = load_checkpoint(checkpoint, device="cpu")
    auto = auto_scale_for(None, info)
    default_iters = model.config.test_iters
    iters_list = [int(i) for i in args.iters.split(",")]
    scales = [auto if s == "auto" else float(s) for s in args.scales.split(",")]
    figures = {"benchmark": "inference", "model": str(args.model), "pair": "motorcycle 741x500",
               "threads": threads, "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
               "load_start": [round(v, 2) for v in os.getloadavg()], "repeats": args.repeats,
               "default": {"iters": default_iters, "scale": "auto"}}
    settings = {"sgbm": (sgbm_predictor(), 1.0)}
    for iters in iters_list:
        for name, predict in (("torch", model_predictor(model, iters=iters)),
                              ("onnx", padded_predictor(onnx_network(model, checkpoint, iters)))):
            for scale in scales if iters == default_iters else [auto]:
                settings[f"{name} {iters} iters scale {'auto' if scale is auto else f'{scale:g}'}"] = (predict, scale)
    with tempfile.TemporaryDirectory() as cache:
        os.environ["XDG_CACHE_HOME"] = cache  # fresh exports, timed in the first runs
        first = {key: settle(predict, scale, sample) for key, (predict, scale) in settings.items()}
        seconds = {key: [] for key in settings}
        for _ in range(args.repeats):
            for key, (predict, scale) in settings.items():
                start = time.perf_counter()
                predict_resized(predict, scale, sample.left, sample.right)
                seconds[key].append(time.perf_counter() - start)
    sgbm = statistics.median(seconds["sgbm"])
    figures["settings"] = {key: {"seconds": round(statistics.median(seconds[key]), 4), "scale": first[key][1],
                                 "bad2_all": first[key][2],
                                 "x_sgbm": round(statistics.median(seconds[key]) / sgbm, 2)} for key in settings}
    figures["onnx_first_runs_extra_seconds"] = round(sum(first[k][0] - statistics.median(seconds[k])
                                               for k in settings if k.startswith("onnx")), 1)
    start = time.perf_counter()
    for _ in range(args.repeats):
        auto.choose(sample.left, sample.right)
    figures["auto_choice_seconds"] = round((time.perf_counter() - start) / args.repeats, 4)
    default = f"{default_iters} iters scale auto"
    figures["onnx_speedup_at_default"] = round(figures["settings"][f"torch {default}"]["seconds"]
                                               / figures["settings"][f"onnx {default}"]["seconds"], 2)
    figures["load_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
