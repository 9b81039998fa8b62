"""Rays and volume rendering.

Rays follow the project's convention: pixel (u, v) goes through K^-1 [u+0.5, v+0.5, 1] in
OpenCV camera coordinates. Directions are kept with camera-z component exactly 1 (not unit
length), so the ray parameter t of a point *is* its z-depth in that camera; the metric length
along the ray is t * |d|. Samples lie on a padded [rays, samples] layout between near and far
(z-depths, scene units); only samples in occupied cells of the occupancy grid are evaluated.

Quadrature: alpha_i = 1 - exp(-sigma_i * delta_i) with delta_i the metric length of sample i's
interval, T_i = prod_{j<i} (1 - alpha_j), w_i = T_i alpha_i. Returned per ray:
rgb = sum w_i c_i + (1 - AO) * background, AO = sum w_i (accumulated opacity, in [0,1]),
depth = sum w_i t_i + (1 - AO) * t_far: the expected z-depth, with the missing opacity
placed at the far bound.
"""
from __future__ import annotations

import torch

from factory.nerf.config import RenderConfig
from factory.nerf.space import inverse_spacing, spacing, to_grid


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
                  device, generator=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample z-depths t [R,S] and their interval lengths in t [R,S], uniform in the spacing
    of factory/nerf/space.py. Fitting (perturb): cfg.samples per ray, jittered within each
    bin; rendering: cfg.render_samples (or cfg.samples) at the bin centres."""
    n = cfg.samples if perturb or not cfg.render_samples else cfg.render_samples
    knee = cfg.bound if cfg.contraction else None
    s0, s1 = spacing(torch.tensor(near), knee), spacing(torch.tensor(far), knee)
    edges = inverse_spacing(s0 + (s1 - s0) * torch.linspace(0, 1, n + 1), knee).to(device)  # [S+1]
    if perturb:
        f = torch.rand(n_rays, n, device=device, generator=generator)
    else:
        f = torch.full((n_rays, n), 0.5, device=device)
    width = (edges[1:] - edges[:-1]).expand(n_rays, -1)              # [R,S]
    return edges[:-1] + f * width, width


def far_bound(far: float, cfg: RenderConfig) -> float:
    return cfg.unbounded_far if cfg.contraction else far


def render_rays(model, origins: torch.Tensor, dirs: torch.Tensor, near: float, far: float,
                perturb: bool = False, use_grid: bool = True, generator=None) -> dict:
    """Volume-render rays (origins, dirs [R,3], dirs with camera z = 1) through `model`
    (a NerfModel). Returns rgb [R,3], depth [R] (z-depth), ao [R], and the number of
    evaluated samples ("evaluated")."""
    cfg = model.config.render
    t_far = far_bound(far, cfg)
    t, dt = sample_depths(len(origins), near, t_far, cfg, perturb, origins.device, generator)   # [R,S]
    length = dirs.norm(dim=-1, keepdim=True)                         # [R,1]
    unit = dirs / length
    g = to_grid(origins[:, None] + t[..., None] * dirs[:, None], cfg.bound, cfg.contraction)  # [R,S,3]
    if use_grid and model.config.occupancy.enabled:
        mask = model.grid.occupied(g)                                # [R,S]
    else:
        mask = (g.abs() <= 1).all(-1)
    sigma_s, rgb_s = model.field(g[mask], unit[:, None].expand_as(g)[mask])
    sigma = torch.zeros(mask.shape, device=g.device, dtype=sigma_s.dtype).masked_scatter(mask, sigma_s)
    rgb = torch.zeros((*mask.shape, 3), device=g.device, dtype=rgb_s.dtype).masked_scatter(mask[..., None], rgb_s)
    alpha = 1 - torch.exp(-sigma * dt * length)                      # [R,S]
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha[:, :-1] + 1e-10], 1), 1)
    w = trans * alpha                                                # [R,S]
    ao = w.sum(1)
    color = (w[..., None] * rgb).sum(1) + (1 - ao)[:, None] * model.field.background_rgb(unit, generator if perturb else None)
    depth = (w * t).sum(1) + (1 - ao) * t_far
    return {"rgb": color, "depth": depth, "ao": ao, "evaluated": int(mask.sum()),
            "weights": w, "t": t, "dt": dt}


def distortion_loss(weights: torch.Tensor, t: torch.Tensor, dt: torch.Tensor, near: float, far: float) -> torch.Tensor:
    """mip-NeRF 360's distortion loss on [R,S] weights at sorted depths t (intervals dt),
    with t normalized to [0,1] over [near, far]: sum_ij w_i w_j |u_i - u_j| + 1/3 sum_i w_i^2 du_i,
    the pairwise term in O(S) via prefix sums. Mean over rays; it concentrates each ray's
    weight, removing fog and sharpening depth."""
    u = (t - near) / (far - near)
    du = dt / (far - near)
    w_before = torch.cumsum(weights, 1) - weights                     # [R,S] sum_{j<i} w_j
    wu_before = torch.cumsum(weights * u, 1) - weights * u             # [R,S] sum_{j<i} w_j u_j
    pairwise = 2 * (weights * (u * w_before - wu_before)).sum(1)
    return (pairwise + (weights ** 2 * du).sum(1) / 3).mean()


@torch.no_grad()
def render_image(model, K: torch.Tensor, cam_from_world: torch.Tensor, height: int, width: int,
                 near: float, far: float, use_grid: bool = True) -> dict:
    """One full view -> rgb [H,W,3], depth [H,W] (z-depth), ao [H,W] (chunked, no grad)."""
    o, d = image_rays(K, cam_from_world, height, width)
    chunk = model.config.render.chunk
    parts = [render_rays(model, o[i:i + chunk], d[i:i + chunk], near, far, use_grid=use_grid)
             for i in range(0, len(o), chunk)]
    return {"rgb": torch.cat([p["rgb"] for p in parts]).view(height, width, 3),
            "depth": torch.cat([p["depth"] for p in parts]).view(height, width),
            "ao": torch.cat([p["ao"] for p in parts]).view(height, width)}
