"""What a scene worker samples and keeps: the pose mix, the baseline rule, the rendered size and
the quality gates' thresholds (configs/triplets-*.yaml load into TripletConfig)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class PoseMix:
    """Relative weights of the three pose sources (need not sum to 1)."""
    # the training viewpoints themselves (the paper)
    train: float = field(default=0.5, metadata={"range": "[0, inf)"})
    # training viewpoints perturbed by a small random motion
    jitter: float = field(default=0.25, metadata={"range": "[0, inf)"})
    # slerp + lerp between a training view and a neighbour
    interpolate: float = field(default=0.25, metadata={"range": "[0, inf)"})


@dataclass
class TripletConfig:
    """How poses and baselines are sampled and which triplets are kept.

    height, width: rendered size in pixels = the buffer's sample size.
    jitter_rotation_deg: a jittered pose turns by an angle uniform in [0, this] degrees about a
      random axis; jitter_translation: its centre moves by a length uniform in [0, this] scene
      units in a random direction.
    interpolate_neighbours: an interpolated pose lies between a training view and one of its
      this-many nearest training views (by camera centre), at a uniform fraction.
    baseline_mode: "paper" draws b from ``baselines`` (scene units); "disparity" draws a target
      median disparity uniform in ``disparity_range`` (pixels at the rendered size) and sets
      b = d_target * median(z) / fx from the center depth (rendered first).
    max_reach: in disparity mode b is then capped (capped_baseline) so that the left and the
      right camera each lie within this many of the capture's camera spacings (the median
      distance of a training camera to its nearest one) of some training camera: a NeRF's views
      beyond where the photos were taken are guesses whose labels its own views do not explain
      (fern's cameras span 0.2 scene units, and a 60 px target asked for b up to 0.2). 0: no cap.
      In a row (row_views > 3), in either mode, every further triplet is cut only where both
      its side cameras lie within that reach.
    focal_scale: (lo, hi) with 1 <= lo <= hi; the frame is scaled by s_min * U(lo, hi), where
      s_min is the smallest scale at which the scaled frame covers height x width.
    random_crop: the height x width window is placed uniformly in the scaled frame (whole
      pixels); otherwise centred.
    ao_threshold, min_ao_fraction: the quality gate keeps a triplet only when all values are
      finite, no view is all one colour (an unfitted NeRF's; the buffer would refuse it), and
      at least ``min_ao_fraction`` of the center pixels have AO >= ``ao_threshold``.
    max_warp_ratio: and only when the side views, warped to the center by the rendered
      disparity, explain the center: on those pixels the error of the better warped side view
      is at most this fraction of the better unwarped one's (factory.triplets.gates.warp_ratio;
      0, the default, = no such check).
    row_views: odd number of collinear views rendered around each sampled pose, b apart along
      its x axis, in one render call; the row is cut into up to row_views - 2 triplets, each
      centred on a different view, of baselines b, 2b, ... as the baseline rule allows, each
      gated on its own (factory/triplets/rows.py). 3: one triplet per sampled pose.
    max_attempts: a worker gives up after this many rejected triplets in a row.
    spread_scale: the label confidence stored with a triplet (the record's ``ao``, the weight
      the NS loss gives each label). 0: the center view's AO, as in the paper. > 0 (pixels):
      AO * exp(-(s / spread_scale)^2), s = b * fx * inverse_depth_std the spread of the center
      ray's disparity over its weights (pixels), so a label the NeRF spreads over fog, floaters
      or several layers weighs less; at spread_scale 1, a 0.83 px spread halves it and the
      loss's 0.5 threshold drops it. The AO gate judges AO; the photometric gate, the labels of
      confidence >= ao_threshold.
    A field's ``range`` metadata is the interval of values the config loader accepts.
    """
    height: int = field(default=256, metadata={"range": "[1, inf)"})
    width: int = field(default=320, metadata={"range": "[1, inf)"})
    poses: PoseMix = field(default_factory=PoseMix)
    jitter_rotation_deg: float = field(default=3.0, metadata={"range": "[0, inf)"})
    jitter_translation: float = field(default=0.03, metadata={"range": "[0, inf)"})
    interpolate_neighbours: int = field(default=2, metadata={"range": "[1, inf)"})
    baseline_mode: Literal["paper", "disparity"] = "disparity"
    baselines: list[float] = field(default_factory=lambda: [0.5, 0.3, 0.1], metadata={"range": "(0, inf)"})
    disparity_range: tuple[float, float] = (2.0, 60.0)
    focal_scale: tuple[float, float] = (1.0, 1.25)
    random_crop: bool = True
    ao_threshold: float = field(default=0.5, metadata={"range": "[0, 1]"})
    min_ao_fraction: float = field(default=0.5, metadata={"range": "[0, 1]"})
    max_warp_ratio: float = field(default=0.0, metadata={"range": "[0, inf)"})
    max_reach: float = field(default=2.0, metadata={"range": "[0, inf)"})
    row_views: int = field(default=3, metadata={"range": "[3, inf)"})
    max_attempts: int = field(default=20, metadata={"range": "[1, inf)"})
    spread_scale: float = field(default=0.0, metadata={"range": "[0, inf)"})

    def __post_init__(self):
        checks = [
            (self.poses.train + self.poses.jitter + self.poses.interpolate > 0, "poses: weights must not all be 0"),
            (len(self.baselines) > 0, "baselines: need at least one"),
            (0 < self.disparity_range[0] <= self.disparity_range[1],
             f"disparity_range {list(self.disparity_range)}: need 0 < d_min <= d_max"),
            (1.0 <= self.focal_scale[0] <= self.focal_scale[1],
             f"focal_scale {list(self.focal_scale)}: need 1 <= lo <= hi"),
            (self.row_views % 2 == 1, f"row_views {self.row_views}: need an odd number (a center view and n on each side)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
