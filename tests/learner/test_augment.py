"""Triplet augmentation: flips keep the triplet consistent (left/right swapped, disparity positive),
scaling scales the disparity, network-input jitter leaves the loss views clean, seeded state."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from learner.augment import TripletAugmenter
from learner.config import LOSS_ROWS, AugmentConfig
from learner.errors import LearnerError
from learner.losses import ns_loss
from test_losses import render_triplets, stack

# every random perturbation off; tests switch on the one they check
STILL = AugmentConfig(scale_min=0.0, scale_max=0.0, stretch_prob=0.0, hflip_prob=0.0, vflip_prob=0.0,
                      y_jitter=0.0, rotate_prob=0.0, eraser_prob=0.0, brightness=0.0, contrast=0.0,
                      saturation=(1.0, 1.0), hue=0.0, asymmetric_prob=0.0, gray_prob=0.0)
PHOTOMETRIC = LOSS_ROWS["C"]


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    return stack(render_triplets(tmp_path_factory.mktemp("scene") / "room"))


def photometric(views, disparity) -> float:
    return float(ns_loss([disparity], views.left, views.center, views.right, None, None, PHOTOMETRIC)[0])


def test_still_config_is_the_identity(batch):
    views = TripletAugmenter(STILL, (64, 128))(batch)
    center = batch["center"].permute(0, 3, 1, 2).float() / 255
    assert torch.allclose(views.center, center, atol=1e-5)
    assert torch.allclose(views.net_left, center * 255, atol=1e-3)
    assert torch.equal(views.disparity[:, 0], batch["disparity"])


def test_horizontal_flip_swaps_views_and_keeps_the_disparity_valid(batch):
    views = TripletAugmenter(dataclasses.replace(STILL, hflip_prob=1.0), (64, 128))(batch)
    flip = lambda t: t.flip(-1)  # noqa: E731
    as_float = lambda k: batch[k].permute(0, 3, 1, 2).float() / 255  # noqa: E731
    assert torch.allclose(views.center, flip(as_float("center")), atol=1e-5)
    assert torch.allclose(views.left, flip(as_float("right")), atol=1e-5)
    assert torch.allclose(views.right, flip(as_float("left")), atol=1e-5)
    assert torch.equal(views.disparity[:, 0], flip(batch["disparity"]))
    d = views.disparity
    assert (d > 0).all()
    at_truth = photometric(views, d)
    assert at_truth < photometric(views, -d)
    assert at_truth < photometric(views, d + 2) and at_truth < photometric(views, d - 2)
    unflipped = TripletAugmenter(STILL, (64, 128))(batch)
    assert at_truth == pytest.approx(photometric(unflipped, unflipped.disparity), rel=0.05)


def test_vertical_flip_keeps_the_triplet_consistent(batch):
    views = TripletAugmenter(dataclasses.replace(STILL, vflip_prob=1.0), (64, 128))(batch)
    assert torch.equal(views.disparity[:, 0], batch["disparity"].flip(-2))
    d = views.disparity
    assert photometric(views, d) < photometric(views, d + 2)


def test_scale_and_stretch_scale_the_disparity_with_the_width(batch):
    config = dataclasses.replace(STILL, scale_min=0.5, scale_max=0.5, stretch_prob=1.0, max_stretch=0.2)
    views = TripletAugmenter(config, (48, 96), seed=5)(batch)
    assert views.center.shape == (2, 3, 48, 96) and views.disparity.shape == (2, 1, 48, 96)
    d = views.disparity
    assert d.max() > batch["disparity"].max() * 1.1          # 2^0.5 * 2^U(-0.2, 0.2) >= 1.23
    at_truth = photometric(views, d)
    assert at_truth < photometric(views, d / 1.3)            # unscaled-ish labels fit worse
    assert at_truth < photometric(views, d + 2) and at_truth < photometric(views, d - 2)


def test_network_jitter_leaves_the_loss_views_clean(batch):
    noisy = dataclasses.replace(AugmentConfig(), scale_min=0.0, scale_max=0.0, stretch_prob=0.0,
                                eraser_size=(8, 24))
    geometric_only = dataclasses.replace(noisy, y_jitter=0.0, rotate_prob=0.0, eraser_prob=0.0, brightness=0.0,
                                         contrast=0.0, saturation=(1.0, 1.0), hue=0.0, gray_prob=0.0)
    a = TripletAugmenter(noisy, (64, 128), seed=11)(batch)
    b = TripletAugmenter(geometric_only, (64, 128), seed=11)(batch)
    for key in ("left", "center", "right", "disparity", "ao"):
        assert torch.equal(getattr(a, key), getattr(b, key)), key
    assert (a.net_right - b.net_right).abs().mean() > 1.0     # 0..255 scale
    assert a.net_left.min() >= 0 and a.net_left.max() <= 255


def test_same_seed_same_batch_and_state_round_trip(batch):
    first = TripletAugmenter(AugmentConfig(eraser_size=(8, 24)), (48, 96), seed=3)
    second = TripletAugmenter(AugmentConfig(eraser_size=(8, 24)), (48, 96), seed=3)
    assert torch.equal(first(batch).net_right, second(batch).net_right)
    state = first.get_state()
    expected = first(batch)
    second.set_state(state)
    again = second(batch)
    assert torch.equal(expected.net_right, again.net_right) and torch.equal(expected.disparity, again.disparity)
    assert not torch.equal(expected.net_right, first(batch).net_right)


def test_crop_larger_than_samples_needs_scaling(batch):
    with pytest.raises(LearnerError, match="crop"):
        TripletAugmenter(dataclasses.replace(AugmentConfig(), enabled=False), (128, 256))(batch)
    views = TripletAugmenter(AugmentConfig(eraser_size=(8, 24)), (96, 192))(batch)   # upscales to fit
    assert views.net_right.shape == (2, 3, 96, 192)
