"""Per-image exposure (fit.exposure): a fit recovers the brightness each photo was taken at,
explains its training images better for it, and keeps the images' average exposure."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from factory.nerf import NerfConfig, fit_scene
from factory.nerf.exposure import Exposure
from factory.nerf.views import split_views
from factory.scene import Scene
from factory.scenes.synth import make_scene
from nsf.config import load, resolve_preset

GAIN = 0.7      # training images alternate between GAIN and 1 / GAIN times their true brightness


def test_the_gains_are_centred_so_the_field_keeps_the_average_exposure():
    exposure = Exposure(3)
    with torch.no_grad():
        exposure.log_gain.copy_(torch.tensor([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
        exposure.bias.copy_(torch.tensor([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]]))
    rgb = torch.full((3, 3), 0.5)
    out = exposure(rgb, torch.tensor([0, 1, 2]))                          # [3,3] one ray per image
    assert out[:, 0].tolist() == pytest.approx([0.5 * np.exp(-1) - 0.1, 0.5, 0.5 * np.exp(1) + 0.1], abs=1e-6)
    assert out[:, 1:].flatten().tolist() == pytest.approx([0.5] * 6)
    assert exposure.record()["gain"][1] == [1.0, 1.0, 1.0]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A procedural room whose training photos were taken at alternating exposures (the
    held-out one at the true one)."""
    root = tmp_path_factory.mktemp("exposure") / "room"
    make_scene(root, "room", layout="room", n_views=8, width=96, height=72, seed=3)
    scene = Scene.load(root)
    train, _ = split_views(len(scene.frames), 8)
    for k, i in enumerate(train):
        gain = GAIN if k % 2 == 0 else 1 / GAIN
        pixels = np.asarray(Image.open(scene.image_path(i)), np.float64)
        Image.fromarray(np.clip(pixels * gain, 0, 255).round().astype(np.uint8)).save(scene.image_path(i))
    return root, train


def fitted(room, tmp_path, exposure: bool) -> dict:
    root = tmp_path / f"exposure-{exposure}"
    shutil.copytree(room, root)
    config = load(NerfConfig, resolve_preset("tiny", "nerf"),
                  ["fit.steps=120", "fit.batch_rays=256", "fit.samples_per_batch=16384", f"fit.exposure={exposure}"])
    fit_scene(root, config, progress=False)
    return json.loads((root / "fit.json").read_text())


@pytest.mark.slow
def test_a_fit_with_exposure_recovers_each_photos_gain_and_explains_them_better(room, tmp_path):
    root, train = room
    without, with_ = fitted(root, tmp_path, False), fitted(root, tmp_path, True)
    assert without["exposure"] is None
    gain, bias = (np.array(with_["exposure"][key]) for key in ("gain", "bias"))     # [N,3]
    mean = np.mean([np.asarray(Image.open(Scene.load(root).image_path(i)), np.float64).mean() / 255 for i in train])
    recovered = (gain * mean + bias).mean(axis=1) / mean                  # [N] each photo's brightness over the field's
    applied = np.array([GAIN if k % 2 == 0 else 1 / GAIN for k in range(len(train))])
    assert np.corrcoef(recovered, applied)[0, 1] > 0.95 and np.abs(recovered / applied - 1).max() < 0.2, (recovered, applied)
    train_psnr = lambda report: np.mean([row["train_psnr"] for row in report["psnr_curve"][-2:]])
    assert train_psnr(with_) > train_psnr(without) + 1.0, (train_psnr(with_), train_psnr(without))
