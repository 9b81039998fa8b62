"""Metrics on hand-made arrays whose answers are worked out by hand in the comments."""
from __future__ import annotations

import numpy as np
import pytest

from learner.errors import LearnerError
from learner.metrics import image_metrics, match_size, mean_metrics, region_metrics


def test_bad_and_epe_over_all_and_noc():
    # GT row 1 has six valid pixels; row 2 is unknown in every encoding (NaN, inf, 0, -1).
    gt = np.array([[10, 10, 10, 10, 10, 10],
                   [np.nan, np.inf, 0, -1, 10, 10]], dtype=np.float32)
    gt[1, 4:] = np.nan
    # Errors on the valid pixels: 0, 0.5, 1.5, 2.5, 3.5, 5.0 (EPE = 13/6).
    pred = np.array([[10, 10.5, 8.5, 12.5, 6.5, 15],
                     [99, 99, 99, 99, 99, 99]], dtype=np.float32)
    noc = np.array([[True, True, True, False, False, False],
                    [True, True, True, True, True, True]])
    m = image_metrics(pred, gt, noc, tau=2.0)
    assert m["all"]["epe"] == pytest.approx(13 / 6)
    assert m["all"]["bad1"] == pytest.approx(400 / 6)     # 1.5, 2.5, 3.5, 5.0
    assert m["all"]["bad2"] == pytest.approx(300 / 6)     # 2.5, 3.5, 5.0
    assert m["all"]["bad3"] == pytest.approx(200 / 6)     # 3.5, 5.0
    assert m["all"]["bad4"] == pytest.approx(100 / 6)     # 5.0
    assert m["all"]["bad_tau"] == m["all"]["bad2"]
    # Noc keeps the first three valid pixels only (errors 0, 0.5, 1.5); unknown GT never counts.
    assert m["noc"]["epe"] == pytest.approx(2 / 3)
    assert m["noc"]["bad1"] == pytest.approx(100 / 3)
    assert m["noc"]["bad2"] == 0.0


def test_configurable_threshold():
    gt = np.full((1, 4), 20.0, dtype=np.float32)
    pred = gt + np.array([[0.2, 0.6, 0.8, 1.2]], dtype=np.float32)
    assert image_metrics(pred, gt, tau=0.5)["all"]["bad_tau"] == pytest.approx(75.0)
    assert image_metrics(pred, gt, tau=1.0)["all"]["bad_tau"] == pytest.approx(25.0)


def test_kitti_d1_needs_both_three_pixels_and_five_percent():
    # err 4 on GT 100 is 4 % (not D1); err 4 on GT 20 is 20 % (D1); err 2 on GT 10 is < 3 px.
    gt = np.array([[100.0, 20.0, 10.0, 50.0]], dtype=np.float32)
    pred = np.array([[104.0, 24.0, 12.0, 56.0]], dtype=np.float32)  # last: 6 px, 12 % -> D1
    m = image_metrics(pred, gt)
    assert m["all"]["d1"] == pytest.approx(50.0)
    assert m["all"]["bad3"] == pytest.approx(75.0)


def test_prediction_at_another_width_is_resized_and_rescaled():
    # A fronto-parallel plane at 24 px predicted at half width (12 px there): after resizing
    # to the GT width and scaling by 2 the error is 0.
    gt = np.full((40, 64), 24.0, dtype=np.float32)
    half = np.full((20, 32), 12.0, dtype=np.float32)
    assert match_size(half, gt.shape).shape == gt.shape
    m = image_metrics(half, gt)
    assert m["all"]["epe"] == pytest.approx(0.0, abs=1e-5)
    # Without the value scaling every pixel would be 12 px off.
    assert image_metrics(np.full((40, 64), 12.0, np.float32), gt)["all"]["bad4"] == 100.0


def test_non_finite_prediction_scores_as_zero_and_prediction_may_carry_a_channel_axis():
    gt = np.full((2, 2), 8.0, dtype=np.float32)
    pred = np.array([[[8.0, np.nan], [np.inf, 8.0]]], dtype=np.float32)  # [1,H,W]
    m = image_metrics(pred, gt)
    assert m["all"]["epe"] == pytest.approx(4.0)   # two pixels exact, two scored as 0 (8 px off)
    assert m["all"]["bad2"] == pytest.approx(50.0)


def test_mean_is_over_images_not_pixels_and_skips_missing_regions():
    big = region_metrics(np.zeros(100), np.full(100, 1.5), np.ones(100, bool), 2.0)   # EPE 1.5
    small = region_metrics(np.zeros(1), np.full(1, 5.5), np.ones(1, bool), 2.0)      # EPE 5.5
    mean = mean_metrics([big, None, small])
    assert mean["epe"] == pytest.approx(3.5)   # pooled over pixels it would be ~1.54
    assert mean["bad2"] == pytest.approx(50.0)
    assert mean_metrics([None, None]) is None


def test_empty_noc_is_none_and_bad_shapes_raise():
    gt = np.full((3, 3), 5.0, dtype=np.float32)
    assert image_metrics(gt, gt, np.zeros((3, 3), bool))["noc"] is None
    assert image_metrics(gt, gt)["noc"] is None
    with pytest.raises(LearnerError, match="noc mask"):
        image_metrics(gt, gt, np.ones((2, 3), bool))
