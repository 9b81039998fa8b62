"""Model figures on this machine's CPU, printed as one JSON line.

- params per preset;
- ``tiny`` training step (forward + backward over its train iterations) at 128x256, batch 2;
- ``tiny`` inference at 32 iterations on a Middlebury-Q-sized pair (640x480, a multiple of 32);
- correlation state kept by the all-pairs and lean lookups (bytes each holds beyond the feature
  maps) and one lookup's time, for ``raft-stereo`` (1/4 res) and ``tiny`` (1/8), at 640x480 and
  on a 2880x240 strip (Middlebury-F width): the volume grows with width squared, lean linearly.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/models.py [--threads N] [--repeats R]``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

# The repo root first: this folder's learner.py would otherwise shadow the learner package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learner.models import MODEL_CONFIGS, build_model, describe  # noqa: E402
from learner.models.corr import AllPairsCorr, LeanCorr  # noqa: E402
from nsf.sizes import format_size  # noqa: E402


def _seconds(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` runs after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def train_step_seconds(repeats: int) -> float:
    model = build_model("tiny").train().freeze_bn()
    left, right = torch.rand(2, 3, 128, 256) * 255, torch.rand(2, 3, 128, 256) * 255

    def step():
        model.zero_grad(set_to_none=True)
        sum(p.abs().mean() for p in model(left, right)).backward()
    return _seconds(step, repeats)


def inference_seconds(repeats: int, height: int = 480, width: int = 640, iters: int = 32) -> float:
    model = build_model("tiny").eval()
    left, right = torch.rand(1, 3, height, width) * 255, torch.rand(1, 3, height, width) * 255

    def infer():
        with torch.no_grad():
            model(left, right, iters=iters, final_only=True)
    return _seconds(infer, repeats)


def _state_bytes(corr) -> int:
    """Bytes a lookup object holds besides the encoder's feature maps (volume, or copies and pooled levels)."""
    held = list(corr.pyramid) + ([corr.fmap1] if isinstance(corr, LeanCorr) else [])
    return sum(t.numel() * t.element_size() for t in held)


def corr_memory(preset: str, height: int, width: int) -> dict:
    c = MODEL_CONFIGS[preset]
    h, w = height // 2 ** c.n_downsample, width // 2 ** c.n_downsample
    fmap1, fmap2 = torch.randn(1, c.feature_dim, h, w), torch.randn(1, c.feature_dim, h, w)
    positions = torch.rand(1, 1, h, w) * w
    out = {"image": format_size((height, width)), "grid": format_size((h, w)), "feature_dim": c.feature_dim}
    for name, kind in (("all_pairs", AllPairsCorr), ("lean", LeanCorr)):
        corr = kind(fmap1, fmap2, c.corr_levels, c.corr_radius)
        with torch.no_grad():
            out[f"{name}_state_mb"] = round(_state_bytes(corr) / 2 ** 20, 2)
            out[f"{name}_lookup_ms"] = round(1e3 * _seconds(lambda: corr(positions), 1), 1)
        del corr
    out["all_pairs_over_lean_state"] = round(out["all_pairs_state_mb"] / out["lean_state_mb"], 2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    figures = {
        "device": "cpu", "threads": args.threads, "torch": torch.__version__,
        "params": {name: describe(name)["params"] for name in MODEL_CONFIGS},
        "tiny_train_step_s_128x256_b2": round(train_step_seconds(args.repeats), 3),
        "tiny_train_iters": MODEL_CONFIGS["tiny"].train_iters,
        "tiny_inference_s_640x480_32iters": round(inference_seconds(args.repeats), 3),
        # Middlebury-Q size, and a 240-row strip at Middlebury-F width (state grows linearly with rows).
        "corr": [corr_memory(p, h, w) for p in ("raft-stereo", "tiny") for h, w in ((480, 640), (240, 2880))],
    }
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
