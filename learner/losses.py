"""The NeRF-Supervised loss (paper Sec. 3.3) and its ablations (Tab. 1, see learner.config).

Conventions: images float [B,3,H,W] in [0,1]; disparities [B,1,H,W] in pixels of the center
view, positive; the right-image pixel of center pixel x is at x - d, the left-image pixel at
x + d. Pixel coordinates are column indices (pixel centres at integers), the only grid
convention used here, so a zero disparity warp returns the image bit for bit.

Every term is a per-sample mean, then a mean over the batch: a batch of B gives the mean of B
single-sample losses. Shapes are checked, so a [B,H,W] tensor never silently broadcasts
against a [B,1,H,W] one.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from learner.config import LossConfig

SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2
WARP_CONFIDENCE_EPS = 0.01   # L_rho below which a pixel is too flat to judge a label by (warp_confidence)


def _check(name: str, tensor: torch.Tensor, shape: tuple[int, ...]) -> None:
    if tuple(tensor.shape) != tuple(shape):
        raise ValueError(f"ns_loss: {name} has shape {tuple(tensor.shape)}, expected {tuple(shape)}")


def warp(image: torch.Tensor, disparity: torch.Tensor, side: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct the center view from a side view by horizontal linear interpolation.

    image [B,C,H,W]; disparity [B,1,H,W] pixels. side "right" samples the image at x - d, "left"
    at x + d. Returns (warped [B,C,H,W], valid bool [B,1,H,W]); a pixel whose sample falls
    outside [0, W-1] is invalid (its warped value is the clamped border sample, not black).
    """
    if side not in ("left", "right"):
        raise ValueError(f"warp: side must be 'left' or 'right', got {side!r}")
    b, c, h, w = image.shape
    _check("disparity", disparity, (b, 1, h, w))
    xs = torch.arange(w, device=image.device, dtype=disparity.dtype).view(1, 1, 1, w)
    source = xs - disparity if side == "right" else xs + disparity      # [B,1,H,W] columns
    valid = (source >= 0) & (source <= w - 1)                            # False for NaN too
    source = torch.nan_to_num(source, nan=0.0).clamp(0, w - 1)
    x0 = source.detach().floor()
    frac = (source - x0).to(image.dtype)                                 # [B,1,H,W] in [0,1)
    i0 = x0.long()
    i1 = (i0 + 1).clamp(max=w - 1)
    left_sample = image.gather(3, i0.expand(b, c, h, w))
    right_sample = image.gather(3, i1.expand(b, c, h, w))
    return left_sample + frac * (right_sample - left_sample), valid


def _window_sum_1d(x: torch.Tensor, window: int, dim: int) -> torch.Tensor:
    """Sums of every `window` consecutive entries along `dim` (size n -> n - window + 1) by binary
    doubling: sums of 1, 2, 4, ... consecutive entries, those of window's set bits added up (for
    window 7: 4 full-size additions instead of 6)."""
    n = x.shape[dim] - window + 1
    total, offset, span, power = None, 0, 1, x     # power: sums of `span` consecutive entries
    while True:
        if window & span:
            part = power.narrow(dim, offset, n)
            total = part.clone() if total is None else total.add_(part)
            offset += span
        if 2 * span > window:
            return total
        length = power.shape[dim] - span
        power = power.narrow(dim, 0, length) + power.narrow(dim, span, length)
        span *= 2


def _valid_window_sum(padded: torch.Tensor, window: int) -> torch.Tensor:
    """Sum of every window x window block: [N,C,H+window-1,W+window-1] -> [N,C,H,W] (separable)."""
    return _window_sum_1d(_window_sum_1d(padded, window, -2), window, -1)


class _WindowSum(torch.autograd.Function):
    """``_valid_window_sum`` with its gradient: the window sum of the incoming gradient
    zero-padded by window - 1 on every side (a box filter is its own adjoint, up to the padding).
    CPU's avg_pool2d spends window**2 additions per pixel, forward and backward, and was most of a
    tiny-preset training step (figures: benchmarks/README.md, learner step on CPU)."""

    @staticmethod
    def forward(ctx, padded: torch.Tensor, window: int) -> torch.Tensor:
        ctx.window = window
        return _valid_window_sum(padded, window)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return _valid_window_sum(F.pad(grad, (ctx.window - 1,) * 4), ctx.window), None


def window_mean(x: torch.Tensor, window: int = 7) -> torch.Tensor:
    """Mean over the window x window neighbourhood of every pixel of [B,C,H,W], reflection padding."""
    pad = window // 2
    return _WindowSum.apply(F.pad(x, (pad, pad, pad, pad), mode="reflect"), window) / (window * window)


def window_stats(a: torch.Tensor, window: int = 7) -> tuple[torch.Tensor, torch.Tensor]:
    """(local mean, local mean of a*a) of [B,C,H,W]: the statistics SSIM needs of one image."""
    return window_mean(a, window), window_mean(a * a, window)


def ssim_distance(a: torch.Tensor, b: torch.Tensor, window: int = 7,
                  a_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """(1 - SSIM) / 2 per pixel and channel, clamped to [0,1]; [B,C,H,W] images in [0,1].

    Local statistics over a window x window average with reflection padding. a_stats:
    ``window_stats(a, window)`` when the caller compares one image with many.
    """
    mu_a, mean_aa = a_stats if a_stats is not None else window_stats(a, window)
    mu_b, mean_bb = window_stats(b, window)
    var_a = mean_aa - mu_a * mu_a
    var_b = mean_bb - mu_b * mu_b
    cov = window_mean(a * b, window) - mu_a * mu_b
    numerator = (2 * mu_a * mu_b + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_a * mu_a + mu_b * mu_b + SSIM_C1) * (var_a + var_b + SSIM_C2)
    return ((1 - numerator / denominator) / 2).clamp(0, 1)


def photometric_distance(a: torch.Tensor, b: torch.Tensor, beta: float = 0.85, window: int = 7,
                         a_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """L_rho = beta (1 - SSIM)/2 + (1 - beta) |a - b|, mean over channels -> [B,1,H,W].
    a_stats: as in ``ssim_distance``."""
    if a.shape != b.shape:
        raise ValueError(f"photometric_distance: shapes {tuple(a.shape)} and {tuple(b.shape)} differ")
    per_channel = beta * ssim_distance(a, b, window, a_stats) + (1 - beta) * (a - b).abs()
    return per_channel.mean(dim=1, keepdim=True)


def sequence_weights(n: int, gamma: float = 0.9, kind: str = "raft") -> list[float]:
    """Weights of n predictions (last = final = 1). "raft": gamma_adj^(n-i-1) with
    gamma_adj = gamma^(15/(n-1)) (RAFT-Stereo); "halving": 1/2^(n-i-1) (PSMNet, CFNet)."""
    if n == 1:
        return [1.0]
    ratio = 0.5 if kind == "halving" else gamma ** (15.0 / (n - 1))
    return [ratio ** (n - i - 1) for i in range(n)]


def _sample_mean(values: torch.Tensor, count: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over pixels of each sample ([B,1,H,W] -> [B]), over `count` pixels when given."""
    total = values.flatten(1).sum(1)
    if count is None:
        return total / values[0].numel()
    return total / count.clamp(min=1)


def warp_confidence(left: torch.Tensor, center: torch.Tensor, right: torch.Tensor, labels: torch.Tensor,
                    config: LossConfig, center_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """How well labels [B,1,H,W] explain the center view: [B,1,H,W] in [0,1], no gradient.

    clamp(1 - L_warp / (L_id + WARP_CONFIDENCE_EPS), 0, 1) per pixel (LossConfig.confidence
    "warp"): L_warp the photometric distance to the center of the better of the left and right
    views warped by the label, L_id the better of their unwarped distances. 0 where neither warp
    is in view (a non-finite label included). center_stats: as in ``ssim_distance``.
    """
    with torch.no_grad():
        stats = center_stats if center_stats is not None else window_stats(center, config.ssim_window)

        def distance(view: torch.Tensor) -> torch.Tensor:
            return photometric_distance(center, view, config.beta, config.ssim_window, stats)

        identity = torch.minimum(distance(left), distance(right))
        warped = torch.full_like(labels, float("inf"))                    # inf: no side view sees it
        for view, side in ((left, "left"), (right, "right")):
            reconstruction, valid = warp(view, labels, side)
            warped = torch.where(valid, torch.minimum(warped, distance(reconstruction)), warped)
        return (1 - warped / (identity + WARP_CONFIDENCE_EPS)).clamp(0, 1)   # 1 - inf -> 0


def label_weight(labels: torch.Tensor, confidence: torch.Tensor, config: LossConfig) -> torch.Tensor:
    """eta [B,1,H,W]: the per-pixel weight of L_disp, 0 where the label is unusable.

    A label is usable when finite, > 0 and <= max_disparity and, unless eta == "one", when its
    confidence is above confidence_threshold. eta "one"/"threshold" give 1 there, "ao" the confidence.
    """
    usable = torch.isfinite(labels) & (labels > 0) & (labels <= config.max_disparity)
    if config.eta == "one":
        return usable.to(labels.dtype)
    usable = usable & (confidence > config.confidence_threshold)
    if config.eta == "threshold":
        return usable.to(labels.dtype)
    return torch.where(usable, confidence, torch.zeros_like(confidence))


class _Photometric:
    """The photometric side of the loss for one triplet: identity losses and the automask."""

    def __init__(self, left: torch.Tensor, center: torch.Tensor, right: torch.Tensor, config: LossConfig):
        self.left, self.center, self.right, self.config = left, center, right, config
        self.triplet = config.photometric == "triplet"
        self.center_stats = window_stats(center, config.ssim_window)      # reused by every distance
        identity = self._distance(right)                                   # [B,1,H,W]
        if self.triplet:
            identity = torch.minimum(identity, self._distance(left))
        self.identity = identity

    def _distance(self, reconstruction: torch.Tensor) -> torch.Tensor:
        return photometric_distance(self.center, reconstruction, self.config.beta, self.config.ssim_window,
                                    self.center_stats)

    def __call__(self, disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(loss [B,1,H,W] with 0 where invalid, valid bool [B,1,H,W], automask bool [B,1,H,W])."""
        warped, valid = warp(self.right, disparity, "right")
        loss = torch.where(valid, self._distance(warped), torch.full_like(disparity, float("inf")))
        if self.triplet:
            warped_l, valid_l = warp(self.left, disparity, "left")
            loss_l = torch.where(valid_l, self._distance(warped_l), torch.full_like(disparity, float("inf")))
            loss = torch.minimum(loss, loss_l)
            valid = valid | valid_l
        loss = torch.where(valid, loss, torch.zeros_like(loss))
        if self.config.automask:
            keep = loss.detach() < self.identity
        else:
            keep = torch.ones_like(valid)
        return loss, valid, keep


def ns_loss(predictions: list[torch.Tensor], left: torch.Tensor, center: torch.Tensor, right: torch.Tensor,
            nerf_disparity: torch.Tensor | None, ao: torch.Tensor | None,
            config: LossConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """The NS loss over a sequence of predictions -> (scalar, figures of the final prediction).

    predictions: list of [B,1,H,W] disparities (last = final); left/center/right [B,3,H,W] in
    [0,1]; nerf_disparity [B,1,H,W] pixels and ao [B,1,H,W] in [0,1]: the labels and their
    confidence (NeRF disparity and AO, or SGM labels with confidence 1/0), None when
    config.proxy is None. config.confidence "warp" replaces that confidence by
    ``warp_confidence`` of the labels, "ao-warp" multiplies it by that (once per call). Per prediction:
    gamma_disp * mean(eta |label - d|) + gamma_3rho * sum(mu * w * L_ph) / #valid, with w = 1 - eta
    when config.complement else 1, #valid the pixels seen by at least one side view.
    Figures: "loss", "photometric", "disparity" (unweighted final-prediction terms),
    "automask" (fraction of pixels kept), "eta" (mean label weight).
    """
    if not predictions:
        raise ValueError("ns_loss: no predictions")
    b, _, h, w = center.shape
    for name, image in (("left", left), ("center", center), ("right", right)):
        _check(name, image, (b, 3, h, w))
    for i, pred in enumerate(predictions):
        _check(f"predictions[{i}]", pred, (b, 1, h, w))
    photometric = _Photometric(left, center, right, config) if config.photometric != "none" else None
    eta = labels = None
    if config.proxy is not None:
        if nerf_disparity is None or ao is None:
            raise ValueError(f"ns_loss: proxy {config.proxy!r} needs labels and their confidence")
        _check("nerf_disparity", nerf_disparity, (b, 1, h, w))
        _check("ao", ao, (b, 1, h, w))
        nerf_disparity, ao = nerf_disparity.detach(), ao.detach()          # targets: no gradient
        confidence = ao
        if config.confidence != "ao":
            warped = warp_confidence(left, center, right, nerf_disparity, config,
                                     photometric.center_stats if photometric is not None else None)
            confidence = warped if config.confidence == "warp" else ao * warped
        eta = label_weight(nerf_disparity, confidence, config)
        labels = torch.where(eta > 0, nerf_disparity, torch.zeros_like(nerf_disparity))
    ph_weight = (1 - eta) if (eta is not None and config.complement) else None

    total = center.new_zeros(())
    zero = center.new_zeros(b)
    for weight, pred in zip(sequence_weights(len(predictions), config.sequence_gamma, config.sequence), predictions):
        pred = pred.float()
        disp_term, ph_term = zero, zero
        if eta is not None:
            disp_term = _sample_mean(eta * (labels - pred).abs())
        if photometric is not None:
            ph_loss, valid, keep = photometric(pred)
            masked = ph_loss * keep
            if ph_weight is not None:
                masked = masked * ph_weight
            ph_term = _sample_mean(masked, valid.flatten(1).sum(1))
        step_loss = config.gamma_disp * disp_term + config.gamma_3rho * ph_term     # [B]
        total = total + weight * step_loss.mean()
    figures = {"loss": total.detach(), "photometric": ph_term.mean().detach(),
               "disparity": disp_term.mean().detach()}
    if photometric is not None:
        figures["automask"] = keep.float().mean()
    if eta is not None:
        figures["eta"] = eta.mean()
    values = torch.stack(list(figures.values())).tolist()
    return total, dict(zip(figures, values))
