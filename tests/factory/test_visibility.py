"""Cells of the occupancy grid that too few training views see stay empty (occupancy.min_views)."""
from __future__ import annotations

import json

import numpy as np
import torch

from factory.nerf import NerfConfig, fit_scene
from factory.nerf.model import load_checkpoint
from factory.nerf.views import split_views
from factory.nerf.visibility import cell_view_counts, views_seeing
from factory.scene import Scene
from factory.scenes.synth import make_scene
from nsf.config import load, resolve_preset

K = torch.tensor([[[40.0, 0.0, 32.0], [0.0, 40.0, 24.0], [0.0, 0.0, 1.0]]] * 2)      # [2,3,3], 64x48 images
SIZE = torch.tensor([[48, 64]] * 2)


def cameras(x_right: float) -> torch.Tensor:
    """Two cameras looking along +z (identity rotation), at x = 0 and x = x_right -> [2,3,4]."""
    pose = torch.zeros(2, 3, 4)
    pose[:, :, :3] = torch.eye(3)
    pose[1, 0, 3] = -x_right                                         # t = -R c
    return pose


def test_a_point_counts_the_views_it_lies_inside_and_in_front_of():
    # the first camera sees x/z in [-0.8, 0.8) and y/z in [-0.6, 0.6); the second (x-1)/z
    points = torch.tensor([[[0.1, 0.0, 2.0]],        # inside both images
                           [[-1.9, 0.0, 2.0]],       # left of both
                           [[0.0, 0.0, -1.0]],       # behind both
                           [[0.0, 3.0, 2.0]]])       # below both
    assert views_seeing(points, K, cameras(1.0), SIZE).tolist() == [2, 0, 0, 0]
    points = torch.tensor([[[1.5, 0.0, 2.0]]])                       # (1.5)/2 = 0.75 in the first, 0.25 in the second
    assert views_seeing(points, K, cameras(1.0), SIZE).tolist() == [2]
    points = torch.tensor([[[-1.0, 0.0, 2.0]]])                      # -0.5 in the first, -1.0 in the second
    assert views_seeing(points, K, cameras(1.0), SIZE).tolist() == [1]
    # any of a cell's points inside is enough
    assert views_seeing(torch.tensor([[[0.0, 0.0, -1.0], [0.1, 0.0, 2.0]]]), K, cameras(1.0), SIZE).tolist() == [2]


def tiny(*overrides: str) -> NerfConfig:
    return load(NerfConfig, resolve_preset("tiny", "nerf"), list(overrides))


def test_a_fit_keeps_the_cells_fewer_views_see_empty(tmp_path):
    """With min_views=2 the saved grid holds no density in a cell fewer than two training views
    see, and fit.json says which share of the cells they may fill; without it some of those
    cells are occupied."""
    make_scene(tmp_path / "s", "s", layout="room", n_views=6, width=24, height=16, seed=3)
    settings = ["fit.steps=12", "fit.batch_rays=64", "fit.samples_per_batch=4096", "occupancy.warmup_steps=4",
                "occupancy.update_every=4", "occupancy.resolution=16"]
    scene = Scene.load(tmp_path / "s")
    train, _ = split_views(len(scene.frames), tiny().fit.heldout_every)
    views = (torch.tensor(np.stack([scene.frames[i].K for i in train]), dtype=torch.float32),
             torch.tensor(np.stack([scene.frames[i].cam_from_world for i in train]), dtype=torch.float32),
             torch.tensor([(scene.frames[i].height, scene.frames[i].width) for i in train]))

    def fitted(*more):
        report = fit_scene(tmp_path / "s", tiny(*settings, *more), progress=False, force=True)   # each replaces the last
        model, _ = load_checkpoint(tmp_path / "s")
        occupied = model.grid.density.view(-1) > model.grid.sigma_threshold
        return report, occupied, cell_view_counts(model, *views)

    report, occupied, counts = fitted("occupancy.min_views=0")
    assert report.seen_fraction is None and occupied[counts < 2].any()
    report, occupied, counts = fitted("occupancy.min_views=2")
    assert not occupied[counts < 2].any() and occupied[counts >= 2].any()
    assert report.seen_fraction == round(float((counts >= 2).float().mean()), 4) < 1
    assert json.loads((tmp_path / "s" / "fit.json").read_text())["seen_fraction"] == report.seen_fraction
