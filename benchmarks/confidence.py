"""Label confidence against the truth: which per-pixel signal finds the wrong labels a fitted NeRF
renders, on procedural scenes (whose exact depth is known); one JSON line.

For each procedural scene fitted in --workspace (WORKSPACE/scenes/NAME with synth.json and a
fit.json "done"), --triplets triplets are sampled at configs/job-real.yaml's triplet settings
(224x112, median disparity 3-20 px, the pose mix; the gates off) and rendered by the scene's
NeRF, the center also by the exact ray caster. A label is wrong when it is more than 1 px off the
exact disparity (bad-1). Per signal, over the scene's pixels:
- `auroc`: the chance that a wrong label has a lower confidence than a right one (0.5: blind);
- `bad1_kept80`: bad-1 among the 80 % most confident labels (bad-1 of all: `bad1`).
Signals: `ao` (the paper's confidence), `warp` (learner.losses.warp_confidence, the loss's
photometric judgement of the label by its own triplet), `spread` (minus the label's spread over
the ray, b * fx * inverse_depth_std, pixels). For each --scales s, the factor the spread
confidence (triplets.spread_scale = s) gives: `kept` (the share of labels whose confidence
AO * exp(-(spread / s)^2) stays above the loss's threshold 0.5) and `bad1_kept` (bad-1 among them).
"pooled": the same over every scene's pixels.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/confidence.py --workspace WS [--scenes a,b] \\
        [--triplets 4] [--scales 0.5,1,2] [--seed 0]
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.triplets import fitted_scenes  # noqa: E402
from factory.scene import Scene  # noqa: E402
from factory.scenes.synth import SynthRenderer  # noqa: E402
from factory.triplets.poses import CENTER, sample_baseline, sample_pose  # noqa: E402
from factory.triplets.sampling import render_stereo_views  # noqa: E402
from factory.triplets.worker import open_renderer  # noqa: E402
from learner.config import LossConfig  # noqa: E402
from learner.losses import warp_confidence  # noqa: E402
from nsf.jobconfig import load_job  # noqa: E402

JOB_REAL = ROOT / "configs" / "job-real.yaml"
THRESHOLD = LossConfig().confidence_threshold


def auroc(confidence: np.ndarray, wrong: np.ndarray) -> float | None:
    """P(a wrong label's confidence < a right one's), ties counted half (Mann-Whitney U)."""
    n_wrong, n_right = int(wrong.sum()), int((~wrong).sum())
    if not n_wrong or not n_right:
        return None
    order = np.argsort(confidence, kind="stable")
    ranks = np.empty(len(confidence))
    ranks[order] = np.arange(1, len(confidence) + 1)
    values = confidence[order]                                    # ties: their mean rank
    starts = np.r_[0, np.flatnonzero(np.diff(values)) + 1]
    ends = np.r_[starts[1:], len(values)]
    for a, b in zip(starts, ends):
        if b - a > 1:
            ranks[order[a:b]] = (a + b + 1) / 2
    u_right = ranks[~wrong].sum() - n_right * (n_right + 1) / 2     # right labels ranked above wrong ones
    return round(float(u_right / (n_wrong * n_right)), 3)


def scene_pixels(root: Path, config, count: int, seed: int) -> dict[str, np.ndarray]:
    """`count` sampled triplets of the scene -> per center pixel: disparity, exact disparity,
    AO, warp confidence and spread (px), flattened."""
    scene = Scene.load(root)
    nerf, exact = open_renderer(root, "nerf"), SynthRenderer.from_scene(root)
    rng = np.random.default_rng(seed)
    H, W = config.height, config.width
    parts: dict[str, list] = {key: [] for key in ("disparity", "exact", "ao", "warp", "spread")}
    for _ in range(count):
        K, pose = sample_pose(scene, rng, config)
        Ks, poses = torch.tensor(K[None], dtype=torch.float32), torch.tensor(pose[None], dtype=torch.float32)
        center = nerf.render_views(Ks, poses, H, W)
        fx = float(K[0, 0])
        b = sample_baseline(rng, config, fx=fx, center_depth=center["depth"][0], center_ao=center["ao"][0])
        views = render_stereo_views(nerf, K, pose, b, H, W)
        disparity = b * fx / views["depth"][CENTER].clamp_min(1e-9)                 # [H,W]
        rgb = views["rgb"].permute(0, 3, 1, 2)[:, None]                              # [3,1,3,H,W]
        warp = warp_confidence(rgb[0], rgb[1], rgb[2], disparity[None, None], LossConfig())[0, 0]
        truth = b * fx / exact.render_views(Ks, poses, H, W)["depth"][0].clamp_min(1e-9)
        for key, value in (("disparity", disparity), ("exact", truth), ("ao", views["ao"][CENTER]),
                           ("warp", warp), ("spread", b * fx * views["inverse_depth_std"][CENTER])):
            parts[key].append(value.double().flatten().numpy())
    return {key: np.concatenate(value) for key, value in parts.items()}


def figures(pixels: dict[str, np.ndarray], scales: list[float]) -> dict:
    wrong = np.abs(pixels["disparity"] - pixels["exact"]) > 1.0
    out = {"pixels": len(wrong), "bad1": round(float(wrong.mean()), 4)}
    for name, confidence in (("ao", pixels["ao"]), ("warp", pixels["warp"]), ("spread", -pixels["spread"])):
        kept = confidence >= np.quantile(confidence, 0.2)
        out[name] = {"auroc": auroc(confidence, wrong), "bad1_kept80": round(float(wrong[kept].mean()), 4)}
    out["spread_px_q50_90_99"] = np.quantile(pixels["spread"], [0.5, 0.9, 0.99]).round(3).tolist()
    for s in scales:
        kept = pixels["ao"] * np.exp(-(pixels["spread"] / s) ** 2) > THRESHOLD
        out[f"spread_scale_{s:g}"] = {"kept": round(float(kept.mean()), 4),
                                      "bad1_kept": round(float(wrong[kept].mean()), 4) if kept.any() else None}
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--scenes", default="", help="comma-separated names (default: every fitted procedural scene)")
    parser.add_argument("--triplets", type=int, default=4, help="triplets per scene")
    parser.add_argument("--scales", default="0.5,1,2", help="triplets.spread_scale values (pixels)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    names = [s for s in args.scenes.split(",") if s] or [
        n for n in fitted_scenes(args.workspace) if (args.workspace / "scenes" / n / "synth.json").is_file()]
    if not names:
        sys.exit(f"confidence.py: no fitted procedural scene in {args.workspace / 'scenes'}; fit one (nsf scene fit)")
    scales = [float(s) for s in args.scales.split(",") if s]
    with tempfile.TemporaryDirectory() as tmp:
        config = load_job(JOB_REAL, tmp).workers.triplets
    result = {"job": str(JOB_REAL.relative_to(ROOT)), "size": f"{config.width}x{config.height}", "scenes": {}}
    pooled: dict[str, list] = {}
    for name in names:
        pixels = scene_pixels(args.workspace / "scenes" / name, config, args.triplets, args.seed)
        result["scenes"][name] = figures(pixels, scales)
        print(f"confidence.py: {name}: {json.dumps(result['scenes'][name])}", file=sys.stderr, flush=True)
        for key, value in pixels.items():
            pooled.setdefault(key, []).append(value)
    result["pooled"] = figures({k: np.concatenate(v) for k, v in pooled.items()}, scales)
    result["load"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
