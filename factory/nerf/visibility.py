"""How many training views see each cell of the occupancy grid.

A NeRF's density where fewer than two photos look is unconstrained: one view's colour is
explained by any depth along its ray, so the fit is free to put a floater there. With
``occupancy.min_views`` = k a finished fit empties such cells of its occupancy grid (as
Instant-NGP keeps the cells no training camera sees empty, k = 1), so its renders see through
them. A view sees a cell when its centre or one of eight points near its corners projects
inside the image, in front of the camera. Occlusion is not considered: a cell behind a wall
still counts as seen.
"""
from __future__ import annotations

import torch

# cell-local points tested per cell: the centre and eight points just inside the corners (the
# corners themselves can lie at infinity, where contracted and NDC space reach the cube's faces)
_INSET = 0.02
CELL_POINTS = torch.tensor([[0.5, 0.5, 0.5]] + [[x, y, z] for x in (_INSET, 1 - _INSET)
                                                for y in (_INSET, 1 - _INSET) for z in (_INSET, 1 - _INSET)])


def views_seeing(points: torch.Tensor, K: torch.Tensor, cam_from_world: torch.Tensor,
                 size_hw: torch.Tensor) -> torch.Tensor:
    """World points [P,Q,3] (Q points per cell) -> int [P]: how many of the views (K [N,3,3],
    cam_from_world [N,3,4], image size_hw [N,2] in pixels, OpenCV axes) see at least one of
    a cell's Q points inside their image, in front of the camera."""
    count = torch.zeros(points.shape[0], dtype=torch.int32, device=points.device)
    for k in range(len(K)):
        p = points @ cam_from_world[k, :, :3].T + cam_from_world[k, :, 3]     # [P,Q,3] camera frame
        z = p[..., 2]
        uv = (p @ K[k].T)[..., :2] / z.clamp_min(1e-9)[..., None]            # [P,Q,2] pixels
        h, w = size_hw[k, 0], size_hw[k, 1]
        inside = (z > 1e-6) & (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
        count += inside.any(dim=1).int()
    return count


def cell_view_counts(model, K: torch.Tensor, cam_from_world: torch.Tensor, size_hw: torch.Tensor,
                     chunk: int = 16384) -> torch.Tensor:
    """int [r^3] (the grid's flat cell order): how many of the views see each cell of the
    model's occupancy grid (views_seeing), its cell points mapped to world by model.from_grid."""
    grid = model.grid
    dev = grid.density.device
    K, cam_from_world, size_hw = K.to(dev), cam_from_world.to(dev), size_hw.to(dev)
    offsets = CELL_POINTS.to(dev)                                                         # [Q,3]
    out = []
    for part in torch.arange(grid.cfg.resolution ** 3, device=dev).split(chunk):
        g = grid.points_in_cells(part[:, None], offsets)                                  # [p,Q,3] grid coords
        out.append(views_seeing(model.from_grid(g), K, cam_from_world, size_hw))
    return torch.cat(out)
