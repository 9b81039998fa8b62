"""The authors' triplet augmentation on torch batches (settings: learner.config.AugmentConfig).

One bilinear resampling per view does scale, stretch, flips and the crop at once: output pixel
(u, v) of the crop (centre u + 0.5) reads the source at x = (u + 0.5 + ox) / sx in continuous
coordinates (pixel centres at i + 0.5), mirrored to W - x by a horizontal flip. A horizontal
flip also swaps the side views: new left = flip(right), new right = flip(left), so the
flipped center pixel x' still finds its right match at x' - d and its left match at x' + d,
with the same (positive) disparity. Disparity and AO are resampled by nearest neighbour (no
blending across depth edges) and the disparity is multiplied by the x scale.

The photometric loss gets the clean crops; the network inputs additionally get right-image
y-jitter and rotation (imperfect rectification), an eraser on the right, colour jitter and
grayscale. All randomness comes from one seeded torch.Generator (state saved with checkpoints).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from common.record import AO, DISPARITY, VIEWS
from learner.config import AugmentConfig
from learner.errors import LearnerError

# RGB -> YIQ; hue rotates the chroma plane (I, Q).
_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114],
                            [0.596, -0.274, -0.322],
                            [0.211, -0.523, 0.312]])
_LUMA = _RGB_TO_YIQ[0]


@dataclass
class Views:
    """An augmented batch. Loss views in [0,1]; network inputs in [0,255]; all [B,C,h,w]."""

    left: torch.Tensor          # [B,3,h,w] clean, for the photometric loss
    center: torch.Tensor        # [B,3,h,w]
    right: torch.Tensor         # [B,3,h,w]
    net_left: torch.Tensor      # [B,3,h,w] 0..255, the network's left input: the center view, augmented
    net_right: torch.Tensor     # [B,3,h,w] 0..255, the network's right input
    disparity: torch.Tensor     # [B,1,h,w] pixels, center view
    ao: torch.Tensor            # [B,1,h,w] in [0,1]


def to_images(batch_images: torch.Tensor, device: torch.device) -> torch.Tensor:
    """uint8 [B,H,W,3] -> float [B,3,H,W] in [0,1] on `device`."""
    return batch_images.to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)


def _luma(images: torch.Tensor) -> torch.Tensor:
    """[B,3,h,w] -> [B,1,h,w] luminance."""
    return torch.einsum("c,bchw->bhw", _LUMA.to(images), images).unsqueeze(1)


def _hue_rotate(images: torch.Tensor, turns: torch.Tensor) -> torch.Tensor:
    """Rotate the YIQ chroma of [B,3,h,w] images by `turns` [B] fractions of a full circle."""
    to_yiq = _RGB_TO_YIQ.to(images)
    angle = 2 * math.pi * turns
    cos, sin = angle.cos(), angle.sin()
    rot = torch.zeros(len(turns), 3, 3, dtype=images.dtype, device=images.device)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
    matrix = torch.linalg.inv(to_yiq) @ rot @ to_yiq          # [B,3,3] acting on RGB
    return torch.einsum("bij,bjhw->bihw", matrix, images)


class TripletAugmenter:
    """Random augmentation of buffer batches into `Views` of size crop = (h, w) pixels."""

    def __init__(self, config: AugmentConfig, crop: tuple[int, int], seed: int = 0):
        self.config = config
        self.crop = (int(crop[0]), int(crop[1]))
        self.generator = torch.Generator().manual_seed(seed)

    def get_state(self) -> torch.Tensor:
        return self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)

    def _uniform(self, n: int, low: float, high: float) -> torch.Tensor:
        return low + (high - low) * torch.rand(n, generator=self.generator, dtype=torch.float64)

    def _bernoulli(self, n: int, p: float) -> torch.Tensor:
        return torch.rand(n, generator=self.generator) < p

    def __call__(self, batch: dict, device: torch.device | str = "cpu") -> Views:
        """Augment a buffer batch (`common.record`: the views uint8 [B,H,W,3], disparity and AO
        [B,H,W])."""
        device = torch.device(device)
        left, center, right = (to_images(batch[k], device) for k in VIEWS)
        disparity = batch[DISPARITY.name].to(device).float().unsqueeze(1)       # [B,1,H,W]
        ao = batch[AO.name].to(device).float().unsqueeze(1)                     # [B,1,H,W]
        b, _, height, width = center.shape
        ch, cw = self.crop
        cfg = self.config
        if not cfg.enabled and (ch > height or cw > width):
            raise LearnerError(f"augment: crop {cw}x{ch} is larger than the buffer's {width}x{height} (WIDTHxHEIGHT) "
                               "samples; lower the train crop or enable augmentation (it upscales)")
        if cfg.enabled:
            scale = 2.0 ** self._uniform(b, cfg.scale_min, cfg.scale_max)
            stretch = self._bernoulli(b, cfg.stretch_prob).double()
            sx = scale * 2.0 ** (stretch * self._uniform(b, -cfg.max_stretch, cfg.max_stretch))
            sy = scale * 2.0 ** (stretch * self._uniform(b, -cfg.max_stretch, cfg.max_stretch))
            hflip = self._bernoulli(b, cfg.hflip_prob)
            vflip = self._bernoulli(b, cfg.vflip_prob)
        else:
            sx = sy = torch.ones(b, dtype=torch.float64)
            hflip = vflip = torch.zeros(b, dtype=torch.bool)
        min_scale = max(ch / height, cw / width)
        sx, sy = sx.clamp(min=min_scale), sy.clamp(min=min_scale)
        ox = torch.floor(self._uniform(b, 0, 1) * (width * sx - cw + 1e-6).clamp(min=0))
        oy = torch.floor(self._uniform(b, 0, 1) * (height * sy - ch + 1e-6).clamp(min=0))

        flip4 = hflip.to(device).view(b, 1, 1, 1)
        left, right = torch.where(flip4, right, left), torch.where(flip4, left, right)

        u = torch.arange(cw, dtype=torch.float64) + 0.5                          # output columns
        v = torch.arange(ch, dtype=torch.float64) + 0.5
        uu, vv = u.view(1, 1, cw).expand(b, ch, cw), v.view(1, ch, 1).expand(b, ch, cw)

        def grid(us: torch.Tensor, vs: torch.Tensor) -> torch.Tensor:
            """Crop coordinates [B,ch,cw] -> grid_sample grid [B,ch,cw,2] into the source."""
            xs = (us + ox.view(b, 1, 1)) / sx.view(b, 1, 1)
            ys = (vs + oy.view(b, 1, 1)) / sy.view(b, 1, 1)
            xs = torch.where(hflip.view(b, 1, 1), width - xs, xs)
            ys = torch.where(vflip.view(b, 1, 1), height - ys, ys)
            return torch.stack([2 * xs / width - 1, 2 * ys / height - 1], dim=-1).float().to(device)

        clean_grid = grid(uu, vv)
        views = F.grid_sample(torch.cat([left, center, right], 1), clean_grid, mode="bilinear",
                              padding_mode="border", align_corners=False)         # [B,9,ch,cw]
        labels = F.grid_sample(torch.cat([disparity, ao], 1), clean_grid, mode="nearest",
                               padding_mode="border", align_corners=False)        # [B,2,ch,cw]
        out_disp = labels[:, :1] * sx.float().to(device).view(b, 1, 1, 1)
        out_left, out_center, out_right = views[:, 0:3], views[:, 3:6], views[:, 6:9]

        net_left, net_right = out_center, out_right
        if cfg.enabled:
            net_right = self._perturb_right(right, grid, uu, vv)
            net_right = self._erase(net_right)
            net_left, net_right = self._colour(net_left, net_right)
        return Views(left=out_left, center=out_center, right=out_right,
                     net_left=net_left * 255.0, net_right=net_right * 255.0,
                     disparity=out_disp, ao=labels[:, 1:2])

    def _perturb_right(self, right: torch.Tensor, grid, uu: torch.Tensor, vv: torch.Tensor) -> torch.Tensor:
        """The right crop read with a rotation about the crop centre and a vertical shift (pixels)."""
        cfg, n = self.config, len(right)
        ch, cw = self.crop
        rotate = self._bernoulli(n, cfg.rotate_prob).double()
        angle = rotate * torch.deg2rad(self._uniform(n, -cfg.rotate_deg, cfg.rotate_deg))
        dy = self._uniform(n, -cfg.y_jitter, cfg.y_jitter)
        cos, sin = angle.cos().view(n, 1, 1), angle.sin().view(n, 1, 1)
        du, dv = uu - cw / 2, vv - ch / 2
        us = cw / 2 + cos * du - sin * dv
        vs = ch / 2 + sin * du + cos * dv + dy.view(n, 1, 1)
        return F.grid_sample(right, grid(us, vs), mode="bilinear", padding_mode="border", align_corners=False)

    def _erase(self, images: torch.Tensor) -> torch.Tensor:
        """Fill up to eraser_max_count boxes of the [B,3,h,w] images with their mean colour."""
        cfg, n = self.config, len(images)
        ch, cw = self.crop
        active = self._bernoulli(n, cfg.eraser_prob)
        count = torch.randint(1, cfg.eraser_max_count + 1, (n,), generator=self.generator)
        erase = torch.zeros(n, ch, cw, dtype=torch.bool)
        ys, xs = torch.arange(ch).view(1, ch, 1), torch.arange(cw).view(1, 1, cw)
        for k in range(cfg.eraser_max_count):
            size_x = torch.randint(cfg.eraser_size[0], cfg.eraser_size[1] + 1, (n,), generator=self.generator)
            size_y = torch.randint(cfg.eraser_size[0], cfg.eraser_size[1] + 1, (n,), generator=self.generator)
            x0 = (self._uniform(n, 0, 1) * cw).long().view(n, 1, 1)
            y0 = (self._uniform(n, 0, 1) * ch).long().view(n, 1, 1)
            box = (xs >= x0) & (xs < x0 + size_x.view(n, 1, 1)) & (ys >= y0) & (ys < y0 + size_y.view(n, 1, 1))
            erase |= box & (active & (k < count)).view(n, 1, 1)
        mean = images.mean(dim=(2, 3), keepdim=True)                          # [B,3,1,1]
        return torch.where(erase.to(images.device).unsqueeze(1), mean, images)

    def _jitter_factors(self, n: int) -> torch.Tensor:
        """[B,4] brightness, contrast, saturation factors and hue turns."""
        cfg = self.config
        return torch.stack([self._uniform(n, 1 - cfg.brightness, 1 + cfg.brightness),
                            self._uniform(n, 1 - cfg.contrast, 1 + cfg.contrast),
                            self._uniform(n, *cfg.saturation),
                            self._uniform(n, -cfg.hue, cfg.hue)], dim=1)

    def _colour(self, center: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour jitter (the same for both views unless asymmetric) and grayscale, images in [0,1]."""
        cfg, n = self.config, len(center)
        shared = self._jitter_factors(n)
        separate = self._jitter_factors(n)
        asymmetric = self._bernoulli(n, cfg.asymmetric_prob).view(n, 1)
        gray = self._bernoulli(n, cfg.gray_prob).to(center.device).view(n, 1, 1, 1)
        out = []
        for images, factors in ((center, shared), (right, torch.where(asymmetric, separate, shared))):
            f = factors.to(images)
            images = (images * f[:, 0].view(n, 1, 1, 1)).clamp(0, 1)
            mean = _luma(images).mean(dim=(2, 3), keepdim=True)
            images = ((images - mean) * f[:, 1].view(n, 1, 1, 1) + mean).clamp(0, 1)
            luma = _luma(images)
            images = ((images - luma) * f[:, 2].view(n, 1, 1, 1) + luma).clamp(0, 1)
            images = _hue_rotate(images, f[:, 3]).clamp(0, 1)
            out.append(torch.where(gray, _luma(images).expand_as(images), images))
        return out[0], out[1]
