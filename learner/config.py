"""Typed configs of the learner: the NS loss (every row of the paper's Tab. 1), the triplet
augmentation and a training run. Loaded from YAML by ``nsf.config.load(TrainConfig, path)``.

Units: disparities and offsets in pixels, angles in degrees, scale ranges as log2 exponents.
A field's ``range`` metadata is the interval of values the config loader accepts (nsf.config).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, Optional

Photometric = Literal["none", "pair", "triplet"]
Proxy = Literal["nerf", "sgm", "sgm-triplet"]
Eta = Literal["one", "threshold", "ao"]
Confidence = Literal["ao", "warp", "ao-warp"]   # the per-pixel confidence of a label (LossConfig)
SequenceWeights = Literal["raft", "halving"]  # how the predictions of one forward pass are weighted


@dataclass(frozen=True)
class LossConfig:
    """The NS loss and its ablations (paper Sec. 3.3, Tab. 1). Defaults are row (I), the full L_NS.

    L = gamma_disp * eta * L_disp + mu * gamma_3rho * w_ph * L_ph, summed over the network's
    predictions with the sequence weights: "raft" gamma_adj^(N-i-1), gamma_adj =
    sequence_gamma^(15/(N-1)) (RAFT-Stereo's iterations); "halving" 1/2^(N-i-1) (PSMNet's and CFNet's outputs).

    - photometric: "triplet" = L_3rho (per-pixel min of the left and right reconstructions of the
      center), "pair" = 2-view L_rho (right only), "none" = no photometric term.
    - proxy: where the disparity labels come from: "nerf" (rendered disparity, confidence = AO),
      "sgm" (StereoSGBM on (center, right) + left-right check, confidence = label valid),
      "sgm-triplet" (SGBM on both pairs of the triplet, merged), None = no disparity term.
    - eta: per-pixel weight of L_disp: "one" (every valid label), "threshold" (1 where the
      confidence > confidence_threshold else 0), "ao" (the paper's eta_disp: 0 where the
      confidence <= confidence_threshold, else the confidence, AO for the "nerf" proxy).
    - confidence_threshold: the label confidence (dimensionless, [0,1]) at or below which a label
      counts as unusable in L_disp. Not the triplet gate's ``ao_threshold`` (factory's
      TripletConfig), which judges the rendered AO of a whole triplet before it is stored.
    - confidence: the per-pixel confidence c in [0,1] that eta, confidence_threshold and the complement
      (1 - eta) use. "ao" (the paper's): the proxy's own, AO for "nerf", 1/0 label valid for the
      SGM proxies. "warp": how well the label explains the center view, from the triplet itself:
      c = clamp(1 - L_warp / (L_id + eps), 0, 1), eps = 0.01 (learner.losses.WARP_CONFIDENCE_EPS),
      L_warp the photometric distance L_rho (same beta, ssim_window) to the center of the better
      of the left and right views warped by the label, L_id the better of the two unwarped
      (zero-disparity) distances, both dimensionless in [0,1] per pixel; c = 0 where neither
      side view sees the pixel. A ratio, not exp(-L_warp / scale): it needs no scale of the
      images' noise and contrast, and reads as the fraction of the no-shift error that the
      label removes (1: the label reconstructs the center exactly; 0: no better than no shift).
      eps keeps pixels too flat to judge (L_id ~ 0) near 1: the label stays trusted where the
      photometric term cannot decide either. "ao-warp": the product of the two.
    - complement: weight the photometric term by (1 - eta) (the paper's L_NS, row I); otherwise the
      photometric term has weight 1 everywhere (rows G, H: the two terms simply added).
    - automask: Monodepth2's mu, keep pixels whose warped loss beats the unwarped one.
    Labels that are non-finite, <= 0, > max_disparity, or with confidence at or below the
    threshold (when eta != "one") count as zero in L_disp (averaged over all pixels).
    """

    photometric: Photometric = "triplet"
    proxy: Optional[Proxy] = "nerf"
    eta: Eta = "ao"
    confidence: Confidence = "ao"
    complement: bool = True
    automask: bool = True
    gamma_3rho: float = field(default=0.1, metadata={"range": "[0, inf)"})
    gamma_disp: float = field(default=1.0, metadata={"range": "[0, inf)"})
    confidence_threshold: float = field(default=0.5, metadata={"range": "[0, 1]"})
    beta: float = field(default=0.85, metadata={"range": "[0, 1]"})
    ssim_window: int = 7
    max_disparity: float = field(default=512.0, metadata={"range": "(0, inf)"})
    sequence_gamma: float = field(default=0.9, metadata={"range": "(0, 1]"})
    sequence: SequenceWeights = "raft"

    def __post_init__(self) -> None:
        if self.photometric == "none" and self.proxy is None:
            raise ValueError("loss has no term: set photometric to pair/triplet or a proxy")
        if self.ssim_window < 1 or self.ssim_window % 2 == 0:
            raise ValueError(f"ssim_window must be a positive odd number, got {self.ssim_window}")


# Paper Tab. 1 (RAFT-Stereo). (B') needs the network of Aleotti et al. and is not reproduced.
LOSS_ROWS: dict[str, LossConfig] = {
    "A": LossConfig(photometric="pair", proxy=None, eta="one", complement=False),
    "B": LossConfig(photometric="none", proxy="sgm", eta="threshold", complement=False),
    "C": LossConfig(photometric="triplet", proxy=None, eta="one", complement=False),
    "D": LossConfig(photometric="none", proxy="sgm-triplet", eta="threshold", complement=False),
    "E": LossConfig(photometric="none", proxy="nerf", eta="one", complement=False),
    "F": LossConfig(photometric="none", proxy="nerf", eta="threshold", complement=False),
    "G": LossConfig(photometric="pair", proxy="nerf", eta="threshold", complement=False),
    "H": LossConfig(photometric="triplet", proxy="nerf", eta="threshold", complement=False),
    "I": LossConfig(),
}


@dataclass(frozen=True)
class AugmentConfig:
    """The authors' published triplet augmentation.

    Geometric, shared by the three views and the labels: scale 2^U(scale_min, scale_max), stretch
    (x and y scales each multiplied by 2^U(-max_stretch, max_stretch) with probability
    stretch_prob), horizontal flip (flips all three views and swaps left/right so disparity
    stays positive and center-aligned), vertical flip, then a random crop.
    Network inputs only (the photometric loss sees the clean crops): right-image y-jitter and
    rotation about the crop centre, an eraser on the right, colour jitter, grayscale.
    """

    enabled: bool = True
    scale_min: float = -0.2           # log2 of the smallest scale
    scale_max: float = 0.5            # log2 of the largest scale
    stretch_prob: float = field(default=0.8, metadata={"range": "[0, 1]"})
    max_stretch: float = field(default=0.2, metadata={"range": "[0, inf)"})  # log2
    hflip_prob: float = field(default=0.5, metadata={"range": "[0, 1]"})
    vflip_prob: float = field(default=0.1, metadata={"range": "[0, 1]"})
    y_jitter: float = field(default=2.0, metadata={"range": "[0, inf)"})  # pixels, right image only (network input)
    rotate_prob: float = field(default=0.5, metadata={"range": "[0, 1]"})
    rotate_deg: float = field(default=0.1, metadata={"range": "[0, inf)"})  # degrees, right image only (network input)
    eraser_prob: float = field(default=0.5, metadata={"range": "[0, 1]"})
    # pixels, side range of each erased box
    eraser_size: tuple[int, int] = field(default=(50, 100), metadata={"range": "[1, inf)"})
    eraser_max_count: int = field(default=2, metadata={"range": "[0, inf)"})
    brightness: float = field(default=0.4, metadata={"range": "[0, 1]"})
    contrast: float = field(default=0.4, metadata={"range": "[0, 1]"})
    saturation: tuple[float, float] = field(default=(0.6, 1.4), metadata={"range": "[0, inf)"})
    hue: float = field(default=0.5 / 3.141592653589793, metadata={"range": "[0, 0.5]"})  # fraction of the hue circle
    # colour jitter drawn separately for center and right
    asymmetric_prob: float = field(default=0.2, metadata={"range": "[0, 1]"})
    gray_prob: float = field(default=0.1, metadata={"range": "[0, 1]"})

    def __post_init__(self) -> None:
        if self.scale_min > self.scale_max:
            raise ValueError(f"scale_min {self.scale_min} > scale_max {self.scale_max}")
        if self.eraser_size[0] > self.eraser_size[1]:
            raise ValueError(f"eraser_size must be (min, max) with min <= max, got {list(self.eraser_size)}")


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Steps count optimizer attempts (skipped non-finite steps included).

    model: the network, a name in learner.models.MODEL_CONFIGS (Python model configs: "tiny",
    "tiny-quarter", "raft-stereo", ...; ``nsf train --describe`` lists them). Two names that
    read alike mean other things: a job file's ``learner.preset: NAME`` is a train preset, a YAML
    file (configs/train-NAME.yaml or a path, also ``nsf train CONFIG``) whose keys fill this
    config under the job's own ``learner.*`` keys (nsf.jobconfig); and a checkpoint file's
    "preset" entry records the ``model`` it was built from.
    validation: "KIND:PATH" of a stereo set with ground truth (learner.datasets), evaluated every
    validate_every steps (0 = never). loss_row: a row of Tab. 1 ("A".."I") replacing ``loss``;
    ``loss.confidence`` (not a column of Tab. 1) still applies on top of the row.
    """

    model: str = "tiny"
    iters: int = field(default=22, metadata={"range": "[1, inf)"})  # recurrent iterations during training
    batch_size: int = field(default=2, metadata={"range": "[1, inf)"})
    crop: tuple[int, int] = field(default=(384, 768), metadata={"range": "[16, inf)"})  # (height, width) pixels
    lr: float = field(default=2e-4, metadata={"range": "(0, inf)"})
    weight_decay: float = field(default=1e-5, metadata={"range": "[0, inf)"})
    pct_start: float = field(default=0.01, metadata={"range": "(0, 1)"})
    grad_clip: float = field(default=1.0, metadata={"range": "(0, inf)"})
    steps: int = field(default=200_000, metadata={"range": "[1, inf)"})
    checkpoint_every: int = field(default=5000, metadata={"range": "[1, inf)"})
    keep_checkpoints: int = field(default=3, metadata={"range": "[1, inf)"})  # newest checkpoints kept in the run folder
    log_every: int = field(default=100, metadata={"range": "[1, inf)"})
    image_every: int = field(default=1000, metadata={"range": "[0, inf)"})
    validate_every: int = field(default=0, metadata={"range": "[0, inf)"})
    validation: Optional[str] = None
    validation_iters: int = field(default=32, metadata={"range": "[1, inf)"})
    device: str = "auto"              # "auto" = cuda when available, else cpu
    amp: bool = True                  # mixed precision (CUDA only)
    seed: int = 0
    # seconds to wait for a batch before failing
    batch_timeout: float = field(default=600.0, metadata={"range": "(0, inf)"})
    # non-finite steps in a row before the run stops
    max_consecutive_skips: int = field(default=50, metadata={"range": "[1, inf)"})
    loss_row: Optional[str] = None
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        if self.loss_row is not None:
            if self.loss_row not in LOSS_ROWS:
                raise ValueError(f"loss_row {self.loss_row!r} unknown (rows: {', '.join(LOSS_ROWS)})")
            row = LOSS_ROWS[self.loss_row]
            terms = replace(self.loss, confidence=row.confidence)       # the fields a row sets
            if terms != LossConfig() and terms != row:
                raise ValueError("set either loss_row or loss (other than loss.confidence), not both")
            object.__setattr__(self, "loss", replace(row, confidence=self.loss.confidence))
        if self.validate_every and not self.validation:
            raise ValueError("validate_every is set but validation (KIND:PATH) is not")

