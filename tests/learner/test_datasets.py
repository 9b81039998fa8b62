"""Readers on the real pairs in ../shared/data, the scikit-image pair, and temp layouts built from them."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from conftest import require_data

from common.pfm import write_pfm
from learner.datasets import legacy_noc, open_dataset, read_gt
from learner.errors import LearnerError
from learner.png16 import write_png16

LEGACY = ("stereo", "middlebury-2001-2006")
TEDDY_H = ("stereo", "middlebury-2014-teddy-H")


def photometric_error(left: np.ndarray, right: np.ndarray, disp: np.ndarray,
                      pixels: np.ndarray | None = None) -> float:
    """Mean |left - right sampled at x - d| (0..255, channel mean, linear along the row) over
    pixels with finite d whose match lies inside the right image (data/README.md's check)."""
    h, w = disp.shape
    src = np.arange(w)[None, :] - np.nan_to_num(disp)
    ok = np.isfinite(disp) & (src >= 0) & (src <= w - 1)
    if pixels is not None:
        ok &= pixels
    x0 = np.clip(np.floor(src).astype(int), 0, w - 2)
    frac = (src - x0)[..., None]
    rows = np.arange(h)[:, None]
    r = right.astype(np.float32)
    warped = r[rows, x0] * (1 - frac) + r[rows, x0 + 1] * frac
    return float(np.abs(warped - left.astype(np.float32)).mean(-1)[ok].mean())


def zero_like(gt: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(gt), 0.0, np.nan)


@pytest.fixture(scope="module")
def legacy() -> dict:
    """name -> StereoSample of every legacy Middlebury scene (read once per module)."""
    return {s.name: s for s in open_dataset(f"middlebury-legacy:{require_data(*LEGACY)}")}


def test_every_legacy_scene_reads_in_the_documented_convention():
    root = require_data(*LEGACY)
    manifest = {e["scene"]: e for e in json.loads((root / "manifest.json").read_text())}
    samples = open_dataset(f"middlebury-legacy:{root}")  # folder form
    assert [s.name for s in samples] == list(manifest)
    assert len(open_dataset(f"middlebury-legacy:{root / 'manifest.json'}")) == len(samples)
    for s in samples:
        entry = manifest[s.name]
        assert s.left.shape == s.right.shape == (entry["height"], entry["width"], 3)
        assert s.left.dtype == np.uint8 and s.gt.dtype == np.float32 and s.ndisp is None
        valid = np.isfinite(s.gt)
        assert valid.mean() > 0.75 and (s.gt[valid] > 0).all() and s.gt[valid].max() < 100
        # value / gt_scale, 0 = unknown, right x = left x - d: reproduces the manifest's check.
        err_gt = photometric_error(s.left, s.right, s.gt)
        assert err_gt == pytest.approx(entry["check_err_gt"], abs=0.01), s.name
        assert err_gt < 0.7 * photometric_error(s.left, s.right, zero_like(s.gt), np.isfinite(s.gt))
        # Noc: present for every scene, inside the valid GT mostly, and photometrically
        # better matched than the occluded rest (occluded pixels see another surface).
        assert s.noc is not None and s.noc.shape == s.gt.shape
        noc = s.noc & valid
        assert 0.7 < noc.sum() / valid.sum() < 0.995, s.name
        occluded = valid & ~s.noc
        assert photometric_error(s.left, s.right, s.gt, noc) < photometric_error(s.left, s.right, s.gt, occluded), s.name


def test_tsukuba_noc_is_its_nonocc_mask_and_derived_noc_follows_the_right_gt(legacy):
    mask = cv2.imread(str(require_data(*LEGACY, "Tsukuba", "nonocc.png")), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(legacy["Tsukuba"].noc, mask == 255)
    # Hand-made row: a foreground step (d = 4) occludes two background pixels (d = 2) to its left
    # in the right view: background pixels x = 4, 5 land on x - 2 = 2, 3, where the right GT is 4.
    gt = np.array([[2, 2, 2, 2, 2, 2, 4, 4, 4, 4]], dtype=np.float32)
    gt_right = np.array([[2, 2, 4, 4, 4, 4, 4, 4, np.nan, np.nan]], dtype=np.float32)
    noc = legacy_noc(gt, gt_right)
    assert noc.tolist() == [[False, False, True, True, False, False, True, True, True, True]]


def test_teddy_h_pfm_ground_truth():
    folder = require_data(*TEDDY_H)
    (s,) = open_dataset(f"middlebury:{folder}", res="H")
    assert s.left.shape == (750, 900, 3) and s.gt.shape == (750, 900)
    assert s.noc is None and s.ndisp is None  # no mask0nocc.png / calib.txt in this sample
    assert int(np.isnan(s.gt).sum()) == 15698  # data/README.md: 15,698 inf pixels
    assert np.nanmin(s.gt) >= 30 and np.nanmax(s.gt) == pytest.approx(106.0)
    manifest = json.loads((folder / "manifest.json").read_text())[0]
    # Bottom-to-top rows flipped: README's 7.40 (reading rows the other way gives 22.6).
    assert photometric_error(s.left, s.right, s.gt) == pytest.approx(manifest["check_err_gt"], abs=0.01)


def test_middlebury_layouts_calib_and_mask(tmp_path):
    teddy = require_data(*TEDDY_H)
    scene = tmp_path / "MiddEval3" / "trainingH" / "Teddy"
    scene.mkdir(parents=True)
    for name in ("im0.png", "im1.png", "disp0GT.pfm"):
        shutil.copy(teddy / name, scene / name)
    (scene / "calib.txt").write_text("cam0=[3000 0 398; 0 3000 375; 0 0 1]\ndoffs=0\nbaseline=80\n"
                                     "width=900\nheight=750\nndisp=128\nvmin=30\nvmax=106\n")
    mask = np.full((750, 900), 255, np.uint8)
    mask[:, :100] = 128  # 128 = occluded in MiddEval3 masks
    cv2.imwrite(str(scene / "mask0nocc.png"), mask)
    for spec in (f"middlebury:{tmp_path / 'MiddEval3'}", f"middlebury:{scene.parent}", f"middlebury:{scene}"):
        (s,) = open_dataset(spec, res="H")
        assert s.name == "Teddy" and s.ndisp == 128
        assert s.noc[:, :100].sum() == 0 and s.noc[:, 100:].all()
    with pytest.raises(LearnerError, match="trainingQ"):
        open_dataset(f"middlebury:{tmp_path / 'MiddEval3'}", res="Q")


def test_eth3d_gt_in_sibling_folder(tmp_path):
    teddy = require_data(*TEDDY_H)
    images = tmp_path / "two_view_training" / "teddy_crop"
    gts = tmp_path / "two_view_training_gt" / "teddy_crop"
    images.mkdir(parents=True)
    gts.mkdir(parents=True)
    (s,) = open_dataset(f"middlebury:{teddy}")
    crop = (slice(200, 296), slice(300, 460))
    cv2.imwrite(str(images / "im0.png"), cv2.cvtColor(s.left[crop], cv2.COLOR_RGB2GRAY))  # ETH3D is grey
    cv2.imwrite(str(images / "im1.png"), cv2.cvtColor(s.right[crop], cv2.COLOR_RGB2GRAY))
    write_pfm(gts / "disp0GT.pfm", s.gt[crop])
    cv2.imwrite(str(gts / "mask0nocc.png"), np.full((96, 160), 255, np.uint8))
    (e,) = open_dataset(f"eth3d:{tmp_path / 'two_view_training'}")
    assert e.left.shape == (96, 160, 3) and np.array_equal(e.left[..., 0], e.left[..., 2])
    np.testing.assert_array_equal(e.gt, s.gt[crop])
    assert e.noc.all()


def test_kitti2015_png16_layout(tmp_path, legacy):
    venus = legacy["Venus"]
    base = tmp_path / "training"
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_noc_0"):
        (base / sub).mkdir(parents=True)
    cv2.imwrite(str(base / "image_2" / "000000_10.png"), venus.left[:, :, ::-1])
    cv2.imwrite(str(base / "image_3" / "000000_10.png"), venus.right[:, :, ::-1])
    write_png16(base / "disp_occ_0" / "000000_10.png", venus.gt)
    write_png16(base / "disp_noc_0" / "000000_10.png", np.where(venus.noc, venus.gt, np.nan))
    (k,) = open_dataset(f"kitti2015:{tmp_path}")
    assert k.name == "000000_10"
    np.testing.assert_array_equal(k.left, venus.left)
    np.testing.assert_allclose(k.gt, venus.gt, atol=0.5 / 256, equal_nan=True)
    assert np.array_equal(k.noc, venus.noc & np.isfinite(venus.gt))
    with pytest.raises(LearnerError, match="colored_0"):
        open_dataset(f"kitti2012:{tmp_path}")


def test_motorcycle_pair_orientation():
    (s,) = open_dataset("motorcycle")
    assert s.left.shape == (500, 741, 3) and s.gt.shape == (500, 741)
    assert 0.05 < np.isnan(s.gt).mean() < 0.1 and np.nanmin(s.gt) > 0
    # right x = left x - d with rows top-to-bottom (measured 7.7 vs 38.6 at d = 0; 47 negated).
    err_gt = photometric_error(s.left, s.right, s.gt)
    assert err_gt < 0.3 * photometric_error(s.left, s.right, zero_like(s.gt), np.isfinite(s.gt))
    assert err_gt < 0.3 * photometric_error(s.left, s.right, -s.gt)


def _folder_dataset(tmp_path, sample, stem="pair"):
    for sub in ("left", "right", "gt"):
        (tmp_path / sub).mkdir(exist_ok=True)
    cv2.imwrite(str(tmp_path / "left" / f"{stem}.png"), sample.left[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "right" / f"{stem}.png"), sample.right[:, :, ::-1])
    write_pfm(tmp_path / "gt" / f"{stem}.pfm", sample.gt)


def test_folder_dataset_and_its_errors(tmp_path, legacy):
    tsukuba = legacy["Tsukuba"]
    _folder_dataset(tmp_path, tsukuba)
    (f,) = open_dataset(f"folder:{tmp_path}")
    np.testing.assert_array_equal(f.gt, tsukuba.gt)
    assert f.noc is None
    # Mismatched image sizes.
    cv2.imwrite(str(tmp_path / "right" / "pair.png"), tsukuba.right[:-1, :, ::-1])
    with pytest.raises(LearnerError, match="mismatched sizes") as info:
        open_dataset(f"folder:{tmp_path}")
    assert "\n" not in str(info.value)
    # Missing GT file.
    (tmp_path / "gt" / "pair.pfm").unlink()
    with pytest.raises(LearnerError, match="ground-truth disparity file not found"):
        open_dataset(f"folder:{tmp_path}")


def test_missing_gt_unknown_kind_and_missing_path(tmp_path):
    teddy = require_data(*TEDDY_H)
    scene = tmp_path / "Teddy"
    scene.mkdir()
    for name in ("im0.png", "im1.png"):
        shutil.copy(teddy / name, scene / name)
    with pytest.raises(LearnerError, match="disp0GT.pfm: ground-truth disparity file not found"):
        open_dataset(f"middlebury:{scene}")
    with pytest.raises(LearnerError, match="unknown dataset kind 'sceneflow'"):
        open_dataset("sceneflow:/data")
    with pytest.raises(LearnerError, match="dataset path not found"):
        open_dataset(f"kitti2015:{tmp_path / 'nope'}")
    with pytest.raises(LearnerError, match="path missing"):
        open_dataset("eth3d")


def test_png16_round_trip(tmp_path):
    disp = np.array([[0.5, 100.25, np.nan], [0.0, 255.99, 3.0]], dtype=np.float32)
    write_png16(tmp_path / "d.png", disp)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.tolist() == [[128, 25664, 0], [0, 65533, 768]]
    back = read_gt(tmp_path / "d.png", "png16", 256)
    np.testing.assert_allclose(back, np.where(disp > 0, disp, np.nan), atol=0.5 / 256, equal_nan=True)
    with pytest.raises(LearnerError, match="16 bits"):
        write_png16(tmp_path / "big.png", np.full((2, 2), 300.0))
