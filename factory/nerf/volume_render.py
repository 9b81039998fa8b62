"""Rays and volume rendering.

Rays follow the project's convention: pixel (u, v) goes through K^-1 [u+0.5, v+0.5, 1] in
OpenCV camera coordinates. Directions are kept with camera-z component exactly 1 (not unit
length), so the ray parameter t of a point *is* its z-depth in that camera; the metric length
along the ray is t * |d|. Samples lie on a padded [rays, samples] layout between near and far
(z-depths, scene units); only samples in occupied cells of the occupancy grid are evaluated.

Quadrature: alpha_i = 1 - exp(-sigma_i * delta_i) with delta_i the metric length of sample i's
interval, T_i = prod_{j<i} (1 - alpha_j), w_i = T_i alpha_i. Returned per ray:
rgb = sum w_i c_i + (1 - AO) * background, AO = sum w_i (accumulated opacity, in [0,1]),
depth = 1 / (sum w_i / t_i + (1 - AO) / t_far): the z-depth of the expected inverse depth
(disparity), with the missing opacity placed at the far bound. Inference rendering also returns
the spread of that inverse depth over the ray's weights, inverse_depth_std = sqrt(sum w_i / t_i^2
/ AO - (sum w_i / t_i / AO)^2) (1 / scene units): about 0 where one thin surface takes the
weight, large where it spreads over fog, floaters or several layers, the labels a NeRF is
unsure of (b * fx times it is a label's spread in pixels). Averaged in disparity, a ray
whose weight spreads over a fuzzy surface gets the disparity a stereo label needs; the
expected z-depth is pulled far by the far samples' long intervals (the triplets' warp ratios
with each: benchmarks/README.md, "Figures behind the code").
"""
from __future__ import annotations

import torch

from factory.nerf.config import RenderConfig
from factory.nerf.space import inverse_spacing, knee_of, spacing


def pixel_rays(K: torch.Tensor, cam_from_world: torch.Tensor, u: torch.Tensor, v: torch.Tensor):
    """Rays through pixel positions (u, v) (continuous pixel coords, centres at i+0.5).

    K [N,3,3], cam_from_world [N,3,4], u, v [N] -> (origins [N,3], dirs [N,3]) in world
    coordinates, dirs with camera-frame z = 1."""
    fx, fy, cx, cy, skew = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 0, 1]
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    d_cam = torch.stack([x, y, torch.ones_like(x)], -1)              # [N,3]
    R, t = cam_from_world[:, :, :3], cam_from_world[:, :, 3]
    dirs = torch.einsum("nji,nj->ni", R, d_cam)                      # R^T d_cam
    origins = -torch.einsum("nji,nj->ni", R, t)                      # camera centres
    return origins, dirs


def image_rays(K: torch.Tensor, cam_from_world: torch.Tensor, height: int, width: int):
    """All pixel-centre rays of one view: K [3,3], cam_from_world [3,4] -> ([H*W,3], [H*W,3])."""
    dev = K.device
    v, u = torch.meshgrid(torch.arange(height, device=dev, dtype=K.dtype) + 0.5,
                          torch.arange(width, device=dev, dtype=K.dtype) + 0.5, indexing="ij")
    n = height * width
    return pixel_rays(K.expand(n, 3, 3), cam_from_world.expand(n, 3, 4), u.reshape(-1), v.reshape(-1))


def sample_depths(n_rays: int, near: float, far: float, cfg: RenderConfig, perturb: bool,
                  device, generator=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample z-depths t [R,S], their interval lengths in t [R,S] and their positions u [R,S]
    in the normalized spacing ([0,1] from near to far), uniform in the spacing of
    factory/nerf/space.py. Fitting (perturb): cfg.samples per ray, jittered within each bin;
    rendering: cfg.render_samples (or cfg.samples) at the bin centres."""
    n = cfg.samples if perturb or not cfg.render_samples else cfg.render_samples
    knee = knee_of(cfg.contraction, cfg.bound, near)
    s0, s1 = spacing(torch.tensor(near), knee), spacing(torch.tensor(far), knee)
    edges = inverse_spacing(s0 + (s1 - s0) * torch.linspace(0, 1, n + 1), knee).to(device)  # [S+1]
    if perturb:
        f = torch.rand(n_rays, n, device=device, generator=generator)
    else:
        f = torch.full((n_rays, n), 0.5, device=device)
    width = (edges[1:] - edges[:-1]).expand(n_rays, -1)              # [R,S]
    t = edges[:-1] + f * width
    return t, width, (spacing(t, knee) - s0.to(device)) / (s1 - s0).to(device)


def far_bound(far: float, cfg: RenderConfig) -> float:
    return cfg.unbounded_far if cfg.contraction else far


def render_rays(model, origins: torch.Tensor, dirs: torch.Tensor, near: float, far: float,
                perturb: bool = False, use_grid: bool = True, generator=None) -> dict:
    """Volume-render rays (origins, dirs [R,3], dirs with camera z = 1) through `model`
    (a NerfModel). Returns rgb [R,3], depth [R] (z-depth), ao [R], and the number of
    evaluated samples ("evaluated"); for the fitting losses, the weights [R,S], the samples'
    z-depths t [R,S] and their positions u [R,S] in the normalized spacing."""
    cfg = model.config.render
    t_far = far_bound(far, cfg)
    t, dt, u = sample_depths(len(origins), near, t_far, cfg, perturb, origins.device, generator)   # [R,S]
    length = dirs.norm(dim=-1, keepdim=True)                         # [R,1]
    unit = dirs / length
    g = model.to_grid(origins[:, None] + t[..., None] * dirs[:, None])  # [R,S,3]
    if use_grid and model.config.occupancy.enabled:
        mask = model.grid.occupied(g)                                # [R,S]
    else:
        mask = (g.abs() <= 1).all(-1)
    view = model.field.view_encoding(unit)                           # [R,V]
    sigma_s, rgb_s = model.field(g[mask], view[:, None].expand(-1, mask.shape[1], -1)[mask])
    sigma = torch.zeros(mask.shape, device=g.device, dtype=sigma_s.dtype).masked_scatter(mask, sigma_s)
    rgb = torch.zeros((*mask.shape, 3), device=g.device, dtype=rgb_s.dtype).masked_scatter(mask[..., None], rgb_s)
    alpha = 1 - torch.exp(-sigma * dt * length)                      # [R,S]
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha[:, :-1] + 1e-10], 1), 1)
    w = trans * alpha                                                # [R,S]
    ao = w.sum(1)
    color = (w[..., None] * rgb).sum(1) + (1 - ao)[:, None] * model.field.background_rgb(unit, generator if perturb else None)
    depth = 1 / ((w / t).sum(1) + (1 - ao) / t_far)
    return {"rgb": color, "depth": depth, "ao": ao, "evaluated": int(mask.sum()), "weights": w, "t": t, "u": u}


def distortion_loss(weights: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """mip-NeRF 360's distortion loss on [R,S] weights of S equal bins at sorted positions u
    [R,S] in the normalized sample spacing ([0,1] from near to far, so far contracted space
    counts like near space): sum_ij w_i w_j |u_i - u_j| + 1/3 sum_i w_i^2 / S, the pairwise
    term in O(S) via prefix sums. Mean over rays; it concentrates each ray's weight, removing
    fog and sharpening depth."""
    w_before = torch.cumsum(weights, 1) - weights                     # [R,S] sum_{j<i} w_j
    wu_before = torch.cumsum(weights * u, 1) - weights * u             # [R,S] sum_{j<i} w_j u_j
    pairwise = 2 * (weights * (u * w_before - wu_before)).sum(1)
    return (pairwise + (weights ** 2).sum(1) / (3 * weights.shape[1])).mean()


def _in_batches(fn, batch: int, *xs: torch.Tensor):
    """fn applied to `batch` rows of xs [P,...] at a time -> its outputs concatenated (a tuple
    when fn returns one): the field's intermediates ([batch, hidden]) then stay in the CPU's
    cache (per point, 262144-point batches took 1.5-2x as long as 8192-32768-point ones)."""
    parts = [fn(*rows) for rows in zip(*(x.split(batch) for x in xs))]
    if isinstance(parts[0], tuple):
        return tuple(torch.cat(p) for p in zip(*parts))
    return torch.cat(parts)


@torch.inference_mode()
def march_rays(model, origins: torch.Tensor, dirs: torch.Tensor, near: float, far: float,
               use_grid: bool = True, segment: int = 8, block: int = 32768, min_transmittance: float = 1e-4,
               min_weight: float = 1e-5, batch: int = 16384) -> dict:
    """Inference rendering (no grad) with early ray termination: the bin-centre samples and
    quadrature of render_rays(perturb=False), evaluated front to back a few samples per ray at a
    time, only for rays whose transmittance is still above `min_transmittance`; the colour MLP
    runs only at samples of weight above `min_weight`. So the result equals render_rays up to
    the skipped weight (< min_transmittance + S * min_weight per ray). A step takes `segment`
    samples of every marching ray, or more once few rays remain, so that it covers at least
    `block` samples: short steps waste few evaluations behind a ray's last visible sample, and
    the per-step overhead stays small next to the step. origins, dirs [R,3] (dirs with camera
    z = 1) -> rgb [R,3], depth [R] (z-depth), ao [R], inverse_depth_std [R] (1 / scene units),
    "evaluated" (density evaluations)."""
    cfg = model.config.render
    t_far = far_bound(far, cfg)
    n, dev = len(origins), origins.device
    t, dt, _ = sample_depths(1, near, t_far, cfg, False, dev)          # [1,S]: the same for every ray
    length = dirs.norm(dim=-1)                                         # [R]
    unit = dirs / length[:, None]
    view = model.field.view_encoding(unit)                             # [R,V]
    ao, disparity, color = torch.zeros(n, device=dev), torch.zeros(n, device=dev), torch.zeros(n, 3, device=dev)   # disparity: sum w / t
    second = torch.zeros(n, device=dev, dtype=torch.float64)           # sum w / t^2 (float64: a variance is a small difference)
    # the rays still marching, compacted: their index, origin, direction, length, transmittance
    alive, o, d, ln, trans = torch.arange(n, device=dev), origins, dirs, length, torch.ones(n, device=dev)
    evaluated = 0
    with_grid = use_grid and model.config.occupancy.enabled
    s0 = 0
    while s0 < t.shape[1]:
        s1 = min(t.shape[1], s0 + max(segment, -(-block // len(alive))))
        ts, dts = t[:, s0:s1], dt[:, s0:s1]                            # [1,s]
        s0 = s1
        g = model.to_grid(o[:, None] + ts[..., None] * d[:, None])   # [A,s,3]
        mask = model.grid.occupied(g) if with_grid else (g.abs() <= 1).all(-1)            # [A,s]
        flat = mask.view(-1).nonzero().squeeze(1)                      # [M] evaluated samples
        if not len(flat):
            continue
        evaluated += len(flat)
        sigma_s, features = _in_batches(model.field.geometry, batch, g.view(-1, 3).index_select(0, flat))
        tau = torch.zeros(mask.numel(), device=dev, dtype=sigma_s.dtype).index_copy_(0, flat, sigma_s)
        tau = tau.view(mask.shape) * dts * ln[:, None]                  # [A,s] optical depth per sample
        before = tau.cumsum(1)                                          # [A,s] up to and including i
        w = (trans[:, None] * torch.exp(tau - before)) * (1 - torch.exp(-tau))   # [A,s] T_i alpha_i
        ray_s = flat // mask.shape[1]                                   # [M] ray (index into alive)
        w_s = w.view(-1).index_select(0, flat)
        shade = (w_s > min_weight).nonzero().squeeze(1)
        ray_shade = alive.index_select(0, ray_s.index_select(0, shade))  # [m] ray (index into the input)
        rgb = _in_batches(model.field.color, batch, features.index_select(0, shade), view.index_select(0, ray_shade))
        color.index_add_(0, ray_shade, w_s.index_select(0, shade)[:, None] * rgb)
        ao.index_add_(0, alive, w.sum(1))
        disparity.index_add_(0, alive, (w / ts).sum(1))
        second.index_add_(0, alive, (w.double() / ts.double() ** 2).sum(1))
        trans = trans * torch.exp(-before[:, -1])
        keep = (trans > min_transmittance).nonzero().squeeze(1)
        if len(keep) < len(alive):
            if not len(keep):
                break
            alive, o, d, ln, trans = (x.index_select(0, keep) for x in (alive, o, d, ln, trans))
    color += (1 - ao)[:, None] * model.field.background_rgb(unit)
    depth = 1 / (disparity + (1 - ao) / t_far)
    covered = ao.double().clamp_min(1e-6)
    variance = second / covered - (disparity.double() / covered) ** 2
    spread = variance.clamp_min(0).sqrt().to(ao.dtype)
    return {"rgb": color, "depth": depth, "ao": ao, "inverse_depth_std": spread, "evaluated": evaluated}


@torch.inference_mode()
def render_image(model, K: torch.Tensor, cam_from_world: torch.Tensor, height: int, width: int,
                 near: float, far: float, use_grid: bool = True) -> dict:
    """One full view -> rgb [H,W,3], depth [H,W] (z-depth), ao [H,W], inverse_depth_std [H,W]
    (march_rays in chunks of render.chunk rays)."""
    o, d = image_rays(K, cam_from_world, height, width)
    chunk = model.config.render.chunk
    parts = [march_rays(model, o[i:i + chunk], d[i:i + chunk], near, far, use_grid=use_grid)
             for i in range(0, len(o), chunk)]
    out = {key: torch.cat([p[key] for p in parts]).view(height, width) for key in ("depth", "ao", "inverse_depth_std")}
    return {"rgb": torch.cat([p["rgb"] for p in parts]).view(height, width, 3), **out}
