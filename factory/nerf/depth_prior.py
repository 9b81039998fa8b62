"""Depth from the capture's own sparse points, as a fitting loss (the idea of DS-NeRF): rays
through a triangulated point should end at the point.

When a fit starts with ``fit.depth`` > 0, its training images are matched and triangulated with
the scene's cameras (factory.scenes.triangulate: SIFT matches between each view and its next two,
kept when they reproject within 2 px in both). Each point gives one ray in each of the two
views it came from, through its projection there, whose target is the point's z-depth in that
camera. Dropped: points whose two viewing rays meet at less than MIN_ANGLE_DEG (their depth is
uncertain along the ray) and points nearer than the scene's near bound.

The loss of a ray is its weight-averaged relative disparity error,
sum_i w_i |z / t_i - 1| + (1 - AO) |z / t_far - 1| (t_i the samples' z-depths, z the target),
averaged over a batch of such rays. It is measured in disparity, the quantity a stereo label
is: weight in front of the point (a floater) costs in proportion to how much nearer it is,
while weight behind it costs at most 1.
"""
from __future__ import annotations

import time

import cv2
import numpy as np
import torch

from factory.nerf.volume_render import pixel_rays
from factory.scene import Scene, camera_centers
from factory.scenes.triangulate import triangulate_views

MIN_ANGLE_DEG = 1.0     # the smallest angle between a point's two viewing rays that is kept


class DepthRays:
    """The depth rays of a scene's training views: for each, its view (an index into the
    training views), the pixel position (u, v) of the point's projection (continuous pixel
    coordinates) and the target z-depth (scene units)."""

    def __init__(self, scene: Scene, train_ids: list[int], K: torch.Tensor, pose: torch.Tensor):
        """K [N,3,3], pose [N,3,4]: the training views' cameras (RayBatches.K, .pose)."""
        start = time.perf_counter()
        self.K, self.pose = K, pose
        grays = [cv2.cvtColor(scene.load_image(i), cv2.COLOR_RGB2GRAY) for i in train_ids]
        Kn, Pn = K.double().cpu().numpy(), pose.double().cpu().numpy()
        points, pair = triangulate_views(grays, Kn, Pn)                      # [P,3], [P,2]
        rays = points[:, None] - camera_centers(Pn)[pair]                    # [P,2,3] centre -> point
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        angle = np.degrees(np.arccos(np.clip((rays[:, 0] * rays[:, 1]).sum(-1), -1.0, 1.0)))   # [P]
        view = pair.reshape(-1)                                              # [2P] one ray per view
        cam = np.einsum("mij,mj->mi", Pn[view, :, :3], np.repeat(points, 2, axis=0)) + Pn[view, :, 3]   # [2P,3]
        keep = np.repeat(angle >= MIN_ANGLE_DEG, 2) & (cam[:, 2] >= scene.near)
        pix = np.einsum("mij,mj->mi", Kn[view], cam)                         # [2P,3]
        self.view = torch.as_tensor(view[keep], device=K.device)
        self.uv = torch.as_tensor(pix[keep, :2] / pix[keep, 2:], dtype=torch.float32, device=K.device)
        self.z = torch.as_tensor(cam[keep, 2], dtype=torch.float32, device=K.device)
        self.record = {"points": int(len(points)), "rays": len(self.z),
                       "seconds": round(time.perf_counter() - start, 3)}

    def __len__(self) -> int:
        return len(self.z)

    def sample(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """n random depth rays -> (origins [n,3], dirs [n,3] with camera z = 1, target z [n])."""
        k = torch.randint(len(self.z), (n,), device=self.z.device, generator=generator)
        view = self.view[k]
        o, d = pixel_rays(self.K[view], self.pose[view], self.uv[k, 0], self.uv[k, 1])
        return o, d, self.z[k]


def depth_loss(weights: torch.Tensor, t: torch.Tensor, ao: torch.Tensor, t_far: float, z: torch.Tensor) -> torch.Tensor:
    """Mean over rays of sum_i w_i |z / t_i - 1| + (1 - AO) |z / t_far - 1|: weights, t [R,S]
    (render_rays' weights and sample z-depths), ao [R], target z-depths z [R]."""
    z = z[:, None]                                                           # [R,1]
    spread = (weights * (z / t - 1).abs()).sum(1)
    return (spread + (1 - ao) * (z[:, 0] / t_far - 1).abs()).mean()
