"""How `--scale auto`'s target was chosen: the rule's mean bad-2 for each target disparity, from
a model's per-image results at the fixed scales the rule can pick; prints one JSON line.

Run: ``OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/autoscale.py`` (ns-tiny on the 35
legacy Middlebury pairs at 0.5, 0.625, 0.75, 0.875 and 1: some minutes on one core), or with
``--results S1.json S2.json ...`` from earlier `nsf eval --json` runs at fixed scales instead of
evaluating (``--quick``: 4 pairs at 0.75 and 1); ``--labels BUFFER ...`` prints instead the
training-label quantile of each buffer and the target a model trained on it gets (how
learner.autoscale.REFERENCE_LABELS_PX was measured). For each target T the rule
(learner.autoscale.AutoScale with ``target_px=T``) picks each pair's scale from its coarse
estimate, and the pair scores what it scored at that scale (a picked scale that was not
evaluated counts the nearest one that was).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# Run as a script, this folder comes first on sys.path and its learner.py would shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from buffer import Store  # noqa: E402
from common.record import AO, DISPARITY  # noqa: E402
from learner.autoscale import (LABEL_BINS, LABEL_QUANTILE, NETWORK, AutoScale, auto_scale_for,  # noqa: E402
                               label_histogram, labels_quantile)
from learner.config import LossConfig  # noqa: E402
from learner.datasets import open_dataset  # noqa: E402
from learner.evaluate import evaluate, make_predictor  # noqa: E402
from learner.sgbm import coarse_top_disparity  # noqa: E402
from nsf.modelref import resolve_model  # noqa: E402

DATA = Path(os.environ.get("NSF_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
THRESHOLD = LossConfig().confidence_threshold
LEGACY = f"middlebury-legacy:{DATA / 'stereo' / 'middlebury-2001-2006' / 'manifest.json'}"


def buffer_labels(url: str) -> dict:
    """{"triplets", "labels_px" (the quantile of their labels, as the learner counts them), "target_px"}."""
    import torch
    store = Store.open(url, read_only=True)
    counts = torch.zeros(LABEL_BINS, dtype=torch.float64)
    slots = [i for i, meta in enumerate(store.read_meta_rows()) if isinstance(meta, dict)]
    for slot in slots:
        arrays = store.read_slot(slot)[0]
        counts += label_histogram(torch.from_numpy(arrays[DISPARITY.name].copy()),
                                  torch.from_numpy(arrays[AO.name].astype("float32")), THRESHOLD)
    return {"triplets": len(slots), "labels_px": labels_quantile(counts),
            "target_px": auto_scale_for(None, {"label_histogram": counts.tolist()}).target_px}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="ns-tiny", help="checkpoint or shipped model name (default ns-tiny)")
    parser.add_argument("--dataset", default=LEGACY, help="KIND:PATH (default the 35 legacy Middlebury pairs)")
    parser.add_argument("--scales", default="0.5,0.625,0.75,0.875,1", help="fixed scales to evaluate")
    parser.add_argument("--results", nargs="+", type=Path, metavar="JSON",
                        help="nsf eval --json files of --dataset, one per fixed scale, instead of evaluating")
    parser.add_argument("--targets", default="42,46,50,54,58,62,66,70,74,78",
                        help="target disparities to try, px, comma-separated")
    parser.add_argument("--quick", action="store_true", help="4 pairs at 0.75 and 1 (a smoke run)")
    parser.add_argument("--labels", nargs="+", metavar="BUFFER",
                        help="instead: the training-label quantile (learner.autoscale.labels_quantile) of each "
                             "buffer's stored triplets and the target auto_scale_for gives a model trained on them")
    args = parser.parse_args()
    if args.labels:
        print(json.dumps({"benchmark": "autoscale-labels", "quantile": LABEL_QUANTILE,
                          "buffers": {url: buffer_labels(url) for url in args.labels}}))
        return
    samples = open_dataset(args.dataset)[:4 if args.quick else None]
    if args.results:
        results = [json.loads(path.read_text()) for path in args.results]
    else:
        predict, label = make_predictor(resolve_model(args.model, None), device="cpu")
        scales = [0.75, 1.0] if args.quick else [float(x) for x in args.scales.split(",")]
        results = [evaluate(predict, samples, name=args.dataset, method=label, scale=x) for x in scales]
    bad2 = {float(r["scale"]): {row["name"]: row["all"]["bad2"] for row in r["per_image"]} for r in results}
    top = {s.name: coarse_top_disparity(s.left, s.right) for s in samples}
    figures = {"benchmark": "autoscale", "dataset": args.dataset, "step": NETWORK.step,
               "fixed": {f"{scale:g}": round(sum(v.values()) / len(v), 2) for scale, v in sorted(bad2.items())},
               "estimate_px": {name: None if t is None else round(t, 1) for name, t in top.items()}, "rule": {}}
    for target in (float(t) for t in args.targets.split(",")):
        rule = AutoScale(target_px=target, min_scale=NETWORK.min_scale, step=NETWORK.step)
        scores, picked = [], []
        for s in samples:
            wanted = rule.choose(s.left, s.right)
            scale = min(bad2, key=lambda k: abs(k - wanted))
            scores.append(bad2[scale][s.name])
            picked.append(scale)
        figures["rule"][f"{target:g}"] = {"bad2_all": round(sum(scores) / len(scores), 2),
                                          "scales": {f"{k:g}": picked.count(k) for k in sorted(set(picked))}}
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
