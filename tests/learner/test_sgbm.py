"""SGBM baseline on the real Middlebury pairs of ../shared/data, and its building blocks."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import require_data

from learner.datasets import open_dataset
from learner.errors import LearnerError
from learner.evaluate import evaluate, sgbm_predictor, zero_predictor
from learner.metrics import image_metrics
from learner.sgbm import estimate_num_disparities, fill_holes_rowwise, lr_consistent, sgbm_disparity


@pytest.fixture(scope="module")
def legacy() -> dict:
    return {s.name: s for s in open_dataset(f"middlebury-legacy:{require_data('stereo', 'middlebury-2001-2006')}")}


def test_teddy_h_sgbm_far_below_zero_disparity():
    (teddy,) = open_dataset(f"middlebury:{require_data('stereo', 'middlebury-2014-teddy-H')}")
    sgbm = evaluate(sgbm_predictor(), [teddy])
    zero = evaluate(zero_predictor(), [teddy])
    # Measured: SGBM bad-2 All 12.4 %, EPE 2.3 px; zero disparity bad-2 100 %, EPE 54.8 px
    # (the GT spans 30-106 px).
    assert sgbm["all"]["bad2"] < 20.0
    assert zero["all"]["bad2"] > 99.0
    assert sgbm["all"]["epe"] < 0.1 * zero["all"]["epe"]


def test_legacy_set_per_image_results_plausible(legacy):
    result = evaluate(sgbm_predictor(), legacy.values(), threshold=2.0)
    assert result["n_images"] == 35
    # Measured: mean bad-2 All 8.8 % (Noc 5.5 %), worst images Midd1/Midd2/Monopoly ~31-33 %
    # (large textureless areas), best ~1 %; mean EPE 1.3 px.
    assert result["all"]["bad2"] < 12.0
    assert result["noc"]["bad2"] < result["all"]["bad2"]
    for row in result["per_image"]:
        zero_epe = float(np.nanmean(legacy[row["name"]].gt))
        assert row["all"]["bad2"] < 45.0, row["name"]
        assert row["all"]["epe"] < 0.5 * zero_epe, row["name"]  # Monopoly worst: 9.3 of 24.7


def test_left_right_check_drops_mostly_wrong_pixels(legacy):
    s = legacy["Teddy"]
    unchecked = sgbm_disparity(s.left, s.right, lr_check=False)
    checked = sgbm_disparity(s.left, s.right, lr_check=True)
    valid = np.isfinite(s.gt)
    kept, dropped = np.isfinite(checked), np.isfinite(unchecked) & ~np.isfinite(checked)
    assert kept.sum() < np.isfinite(unchecked).sum()
    bad = np.abs(unchecked - s.gt) > 2
    # Measured: ~4 % wrong among kept pixels, the majority wrong among the dropped ones.
    assert bad[kept & valid].mean() < 0.08
    assert bad[dropped & valid].mean() > 3 * bad[kept & valid].mean()
    # The check drops a far larger share of the occluded pixels SGBM matched than of the
    # non-occluded ones (measured ~19 % vs ~3 %).
    matched = np.isfinite(unchecked) & valid
    share_occ = dropped[matched & ~s.noc].mean()
    share_noc = dropped[matched & s.noc].mean()
    assert share_occ > 3 * share_noc


def test_hole_filling_makes_a_dense_map_that_scores_better_than_zero_filling(legacy):
    s = legacy["Cones"]
    sparse = sgbm_disparity(s.left, s.right)
    dense = sgbm_disparity(s.left, s.right, fill_holes=True)
    assert np.isfinite(dense).all() and dense.dtype == np.float32
    kept = np.isfinite(sparse)
    np.testing.assert_array_equal(dense[kept], sparse[kept])
    # Metrics score NaN as 0: the background fill must beat that (measured 8.9 % vs 16.7 %).
    assert image_metrics(dense, s.gt)["all"]["bad2"] < 0.7 * image_metrics(sparse, s.gt)["all"]["bad2"]


def test_right_view_by_mirroring_matches_the_right_gt(legacy):
    s = legacy["Teddy"]
    raw = cv2.imread(str(require_data("stereo", "middlebury-2001-2006", "Teddy", "disp6.png")), cv2.IMREAD_GRAYSCALE)
    right_gt = np.where(raw > 0, raw / 4.0, np.nan)  # gt_scale 4; left x = right x + d
    mirrored = sgbm_disparity(s.right[:, ::-1].copy(), s.left[:, ::-1].copy(), lr_check=False)[:, ::-1]
    # Measured: bad-2 ~10 % against the right-view GT (~100 % for the unmirrored left view).
    assert image_metrics(mirrored, right_gt)["all"]["bad2"] < 20.0
    assert image_metrics(sgbm_disparity(s.left, s.right), right_gt)["all"]["bad2"] > 30.0


def test_lr_consistency_and_row_fill_on_hand_made_rows():
    left = np.array([[2.0, 2.0, 2.0, 2.0, 5.0, 5.0]], dtype=np.float32)
    right = np.array([[2.0, 2.0, 2.0, 2.0, 2.0, 2.0]], dtype=np.float32)
    # x=0,1 match outside (x - 2 < 0); x=2,3 agree; x=4,5 land on right disparity 2 != 5.
    assert lr_consistent(left, right, 1.0).tolist() == [[False, False, True, True, False, False]]
    holes = np.array([[np.nan, 7.0, np.nan, np.nan, 3.0, np.nan],
                      [np.nan, np.nan, np.nan, np.nan, np.nan, np.nan]], dtype=np.float32)
    filled = fill_holes_rowwise(holes)
    # Background (smaller) neighbour; edges take their only neighbour; an empty row the image min.
    assert filled.tolist() == [[7.0, 7.0, 3.0, 3.0, 3.0, 3.0], [3.0] * 6]


def test_estimated_range_covers_the_gt_without_overshooting(legacy):
    for name in ("Tsukuba", "Teddy", "Art", "Wood2"):
        s = legacy[name]
        ndisp = estimate_num_disparities(s.left, s.right)
        top = float(np.nanmax(s.gt))
        # Measured: Tsukuba 32 (GT max 14), Teddy 64 (53), Art 112 (75), Wood2 112 (72).
        assert ndisp % 16 == 0 and top <= ndisp <= 2.5 * top + 16, (name, ndisp, top)


def test_bad_input():
    image = np.zeros((32, 48, 3), np.uint8)
    with pytest.raises(LearnerError, match="differ in size"):
        sgbm_disparity(image, image[:, :40])
    with pytest.raises(LearnerError, match="uint8"):
        sgbm_disparity(image.astype(np.float32), image)
