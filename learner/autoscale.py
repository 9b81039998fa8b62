"""``--scale auto``: resize each pair so a network sees the disparities it was trained on.

A stereo network trained on renders whose disparities spanned a range does poorly on pairs
whose disparities lie far beyond it (the shipped ns-tiny, trained on 224x112 triplets of median
disparity 3-28 px, breaks down past ~60-80 px: models/README.md). The rule: a coarse SGBM pass
(:func:`learner.sgbm.coarse_top_disparity`, a few hundredths of a second) estimates the pair's
largest disparities (their 99th percentile, full-size pixels), and the pair is shrunk so that
estimate becomes at most ``target_px`` at the network's input size: the factor ``target_px /
estimate`` rounded down to a multiple of ``step`` (nearby pairs share a size), at least
``min_scale``. Pairs already within it stay at full size: enlarging them costs the square of the
factor in time for little (1.25x took 0.1-0.7 points of bad-2 off the seven Middlebury pairs of
<= 20 px). ``target_px`` was measured with ns-tiny on the shared sets (benchmarks/README.md,
"Auto scale"): larger than the training disparities (the network generalises up to ~60-70 px),
smaller than the disparities where it breaks down.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    import torch

AUTO = "auto"  # the --scale value (and the result JSON's "scale") meaning "chosen per pair"


@dataclass(frozen=True)
class AutoScale:
    """How ``--scale auto`` picks a pair's input scale (a factor of its width and height)."""

    target_px: float | None = 66.0
    """Largest disparity (the coarse estimate's 99th percentile) the network should see at its
    input size, in input pixels; None: always full size (classical matchers search any range,
    and SGBM scored best at full size on every shared set)."""
    min_scale: float = 0.25
    """Smallest factor chosen, however large the disparities (below it thin structures vanish)."""
    step: float = 0.125
    """Factors are rounded down to a multiple of this (fewer distinct input sizes)."""

    def choose(self, left: np.ndarray, right: np.ndarray) -> float:
        """The factor for this pair (uint8 [H,W,3] images): 1 when the estimate fails (no
        texture) or is within ``target_px``."""
        if self.target_px is None:
            return 1.0
        from learner.sgbm import coarse_top_disparity  # OpenCV: not needed to parse --scale
        top = coarse_top_disparity(left, right)
        if top is None or top <= self.target_px:
            return 1.0
        factor = math.floor(self.target_px / top / self.step) * self.step
        return max(self.min_scale, factor)


NETWORK = AutoScale()
FULL_SIZE = AutoScale(target_px=None)

LABEL_BINS = 512            # the training-label histogram's bins: 1 px each over [0, 512); larger labels count in the last
LABEL_QUANTILE = 0.9        # the quantile of a model's training labels that sets its target
REFERENCE_LABELS_PX = 27.5  # that quantile for ns-tiny's recipe, whose target is NETWORK.target_px


def label_histogram(disparity: torch.Tensor, confidence: torch.Tensor, threshold: float) -> torch.Tensor:
    """Counts [LABEL_BINS] (float64) of the labels of a batch (disparity [B,H,W] px of the
    stored triplets, before augmentation) whose confidence is above `threshold` (the loss's)."""
    import torch
    kept = disparity[(confidence > threshold) & torch.isfinite(disparity) & (disparity > 0)]
    bins = kept.double().floor().clamp(max=LABEL_BINS - 1).long()
    return torch.bincount(bins, minlength=LABEL_BINS).double()


def labels_quantile(counts) -> float | None:
    """The LABEL_QUANTILE quantile (px, bin centre) of a label histogram; None when empty."""
    import numpy as np
    counts = np.asarray(counts, dtype=np.float64)
    if counts.sum() <= 0:
        return None
    cumulative = np.cumsum(counts) / counts.sum()
    return float(np.searchsorted(cumulative, LABEL_QUANTILE)) + 0.5


def auto_scale_for(method: str | None, model_info: dict | None = None) -> AutoScale:
    """The rule of a predictor: classical ``method``s (sgbm, zero) see every pair at full size;
    a network the :data:`NETWORK` rule with its target scaled by the disparities it was trained
    on: ``target_px * q / REFERENCE_LABELS_PX``, q the LABEL_QUANTILE quantile of the labels its
    checkpoint counted (``model_info["label_histogram"]``, written by the learner). A model
    trained on narrower disparities is thus fed smaller pairs. A checkpoint without that count
    (written before it was kept, ns-tiny among them) gets the NETWORK target."""
    if method is not None:
        return FULL_SIZE
    q = labels_quantile(model_info["label_histogram"]) if model_info and "label_histogram" in model_info else None
    if q is None:
        return NETWORK
    return AutoScale(target_px=round(NETWORK.target_px * q / REFERENCE_LABELS_PX, 1))

