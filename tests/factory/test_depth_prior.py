"""The sparse-point depth loss (fit.depth): its targets lie on the true surfaces, its value is
the relative disparity error of a ray's weights, and a fit with it ends its rays at the points."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from factory.nerf import NerfConfig, fit_scene
from factory.nerf.depth_prior import DepthRays, depth_loss
from factory.nerf.model import load_checkpoint
from factory.nerf.views import RayBatches, split_views
from factory.nerf.volume_render import far_bound, render_rays
from factory.scene import Scene
from factory.scenes.synth import make_scene
from nsf.config import load, resolve_preset


def test_the_loss_is_the_relative_disparity_error_of_the_rays_weights():
    t = torch.tensor([[1.0, 2.0, 4.0]])                                   # [1,3] sample z-depths
    z = torch.tensor([2.0])
    at = lambda w: depth_loss(torch.tensor([w]), t, torch.tensor([sum(w)]), 100.0, z).item()
    assert at([0.0, 1.0, 0.0]) == pytest.approx(0.0)                      # all weight on the point
    assert at([1.0, 0.0, 0.0]) == pytest.approx(1.0)                      # at half its depth: disparity x2
    assert at([0.0, 0.0, 1.0]) == pytest.approx(0.5)                      # at twice its depth: disparity / 2
    assert at([0.5, 0.5, 0.0]) == pytest.approx(0.5)
    assert at([0.0, 0.0, 0.0]) == pytest.approx(1 - 2.0 / 100.0)          # nothing hit: the far bound
    # a batch is averaged over its rays
    both = depth_loss(torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), t.expand(2, 3), torch.ones(2), 100.0,
                      torch.tensor([2.0, 2.0]))
    assert both.item() == pytest.approx(0.5)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    root = tmp_path_factory.mktemp("depth") / "room"
    make_scene(root, "room", layout="room", n_views=8, width=160, height=120, seed=1)
    return root


def test_the_depth_rays_end_on_the_scenes_true_surfaces(room):
    """Triangulated from the procedural scene's images and exact cameras, the targets agree
    with the exact depth maps at the rays' pixels."""
    scene = Scene.load(room)
    train, _ = split_views(len(scene.frames), 8)
    data = RayBatches(scene, train, "cpu")
    rays = DepthRays(scene, train, data.K, data.pose)
    assert len(rays) > 100 and rays.record["rays"] == len(rays) <= 2 * rays.record["points"]
    errors = []
    for k in range(len(train)):
        mine = rays.view == k
        true = np.load(room / "depth" / f"{train[k]:04d}.npy")           # [H,W] exact z-depth
        u, v = rays.uv[mine].numpy().T
        errors.append(rays.z[mine].numpy() / true[v.astype(int), u.astype(int)] - 1)
    errors = np.abs(np.concatenate(errors))
    assert np.median(errors) < 0.02 and (errors < 0.1).mean() > 0.8, (np.median(errors), (errors < 0.1).mean())


def fitted(root, tmp_path, name: str, depth: float) -> tuple:
    scene_root = tmp_path / name
    shutil.copytree(root, scene_root)
    config = load(NerfConfig, resolve_preset("tiny", "nerf"),
                  ["fit.steps=60", "fit.batch_rays=256", "fit.samples_per_batch=16384", f"fit.depth={depth}",
                   "fit.depth_rays=256"])
    report = fit_scene(scene_root, config, progress=False)
    return scene_root, report


@pytest.mark.slow
def test_a_fit_with_the_depth_loss_ends_its_rays_nearer_the_points(room, tmp_path):
    """The same short fit with and without fit.depth: with it, the loss on the depth rays is
    lower, and fit.json records how many points and rays it used."""
    scene = Scene.load(room)
    train, _ = split_views(len(scene.frames), 8)
    data = RayBatches(scene, train, "cpu")
    rays = DepthRays(scene, train, data.K, data.pose)
    o, d, z = rays.sample(2048, torch.Generator().manual_seed(1))
    losses = {}
    for depth in (0.0, 1.0):
        root, report = fitted(room, tmp_path, f"d{depth}", depth)
        assert (report.depth_points is None) == (depth == 0.0)
        model, _version = load_checkpoint(root)
        with torch.no_grad():
            out = render_rays(model, o, d, scene.near, scene.far)
        losses[depth] = depth_loss(out["weights"], out["t"], out["ao"], far_bound(scene.far, model.config.render), z).item()
    assert json.loads((root / "fit.json").read_text())["depth_points"]["rays"] == len(rays)
    assert losses[1.0] < 0.8 * losses[0.0], losses


def test_a_capture_without_features_fits_with_no_depth_rays(tmp_path):
    """Blank images give SIFT nothing to match: the fit runs on the photometric loss alone and
    says so (0 points, 0 rays)."""
    from PIL import Image
    root = tmp_path / "blank"
    make_scene(root, "blank", layout="room", n_views=6, width=48, height=32, seed=2)
    for image in (root / "images").iterdir():
        Image.new("RGB", Image.open(image).size, (128, 128, 128)).save(image)
    config = load(NerfConfig, resolve_preset("tiny", "nerf"),
                  ["fit.steps=8", "fit.batch_rays=64", "fit.samples_per_batch=4096", "fit.depth=0.1"])
    report = fit_scene(root, config, progress=False)
    assert report.steps == 8
    assert json.loads((root / "fit.json").read_text())["depth_points"] == {
        "points": 0, "rays": 0, "seconds": report.depth_points["seconds"]}
