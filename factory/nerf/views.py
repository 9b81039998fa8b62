"""A scene's images as sources of rays: the train / held-out split and pixel lookup by index."""
from __future__ import annotations

import numpy as np
import torch

from factory.nerf.volume_render import pixel_rays
from factory.scene import Scene


def split_views(n: int, every: int) -> tuple[list[int], list[int]]:
    """(train, held-out) indices: every `every`-th image from 0 is held out (none if every=0)."""
    held = [i for i in range(n) if every and i % every == 0] if n > 2 else []
    return [i for i in range(n) if i not in held], held


class RayBatches:
    """Some images of a scene as one padded uint8 tensor; draws random pixels across them or
    looks pixels up by flat index (image by image, row-major within an image)."""

    def __init__(self, scene: Scene, ids: list[int], device):
        imgs = [scene.load_image(i) for i in ids]
        hm, wm = max(im.shape[0] for im in imgs), max(im.shape[1] for im in imgs)
        pix = np.zeros((len(imgs), hm, wm, 3), np.uint8)
        for k, im in enumerate(imgs):
            pix[k, :im.shape[0], :im.shape[1]] = im
        self.pixels = torch.from_numpy(pix).to(device)                       # [N,Hm,Wm,3]
        self.size = torch.tensor([im.shape[:2] for im in imgs], device=device)  # [N,2] (H, W)
        counts = self.size[:, 0] * self.size[:, 1]                            # [N] pixels per image
        self.start = torch.cumsum(counts, 0) - counts                         # [N] first flat index
        self.total = int(counts.sum())                                        # pixels of all images
        self.K = torch.tensor(np.stack([scene.frames[i].K for i in ids]), dtype=torch.float32, device=device)
        self.pose = torch.tensor(np.stack([scene.frames[i].cam_from_world for i in ids]),
                                 dtype=torch.float32, device=device)

    def sample(self, n: int, generator: torch.Generator, jitter: bool = True):
        """n random training pixels -> (origins [n,3], dirs [n,3], rgb [n,3] in [0,1], image [n]:
        each ray's index into this set's images). With
        `jitter` each ray passes through a uniform random point of its pixel instead of its
        centre, so the field is fitted to the pixel's footprint (what a camera pixel, and the
        synthetic box filter, integrate) rather than to one point of it."""
        dev = self.pixels.device
        img = torch.randint(len(self.pixels), (n,), device=dev, generator=generator)
        hw = self.size[img]
        v = (torch.rand(n, device=dev, generator=generator) * hw[:, 0]).long().clamp_max(hw[:, 0] - 1)
        u = (torch.rand(n, device=dev, generator=generator) * hw[:, 1]).long().clamp_max(hw[:, 1] - 1)
        du, dv = (torch.rand(2, n, device=dev, generator=generator) if jitter
                  else torch.full((2, n), 0.5, device=dev))
        return (*self._rays(img, v, u, du, dv), img)

    def at(self, index: torch.Tensor):
        """Pixel-centre rays of flat pixel indices [n] in [0, total) -> (origins [n,3],
        dirs [n,3], rgb [n,3] in [0,1], image [n])."""
        img = torch.searchsorted(self.start, index, right=True) - 1          # [n] image of each index
        local = index - self.start[img]
        width = self.size[img, 1]
        half = torch.full((len(index),), 0.5, device=index.device)
        return (*self._rays(img, local // width, local % width, half, half), img)

    def _rays(self, img, v, u, du, dv):
        o, d = pixel_rays(self.K[img], self.pose[img], u.float() + du, v.float() + dv)
        return o, d, self.pixels[img, v, u].float() / 255
