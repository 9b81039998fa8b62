"""`nsf eval` / `nsf predict` end to end on real Middlebury pairs, through nsf.cli.main."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from conftest import require_data

from common.pfm import read_pfm, write_pfm
from learner.datasets import StereoSample, open_dataset, read_gt
from learner.metrics import image_metrics
from nsf.cli import main

SCHEMA = {"dataset", "method", "n_images", "threshold", "scale", "all", "noc", "per_image", "seconds_per_image"}
REGION_KEYS = {"epe", "bad1", "bad2", "bad3", "d1"}


@pytest.fixture(scope="module")
def legacy() -> dict:
    return {s.name: s for s in open_dataset(f"middlebury-legacy:{require_data('stereo', 'middlebury-2001-2006')}")}


def _write_folder(root, samples, with_noc=True):
    """A folder:DIR dataset (left/, right/, gt/ PFM, noc/ masks) holding ``samples``."""
    for sub in ("left", "right", "gt", "noc"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for s in samples:
        cv2.imwrite(str(root / "left" / f"{s.name}.png"), s.left[:, :, ::-1])
        cv2.imwrite(str(root / "right" / f"{s.name}.png"), s.right[:, :, ::-1])
        write_pfm(root / "gt" / f"{s.name}.pfm", s.gt)
        if with_noc:
            cv2.imwrite(str(root / "noc" / f"{s.name}.png"), s.noc.astype(np.uint8) * 255)
    return root


def _one_line_error(capsys, code: int, needle: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err and err[-1].startswith("nsf: error:") and needle in err[-1], err


def _predict_then_score(tmp_path, sample, method_args, json_name):
    """Run nsf eval on a one-pair folder and nsf predict on the same pair; return both figures."""
    data = _write_folder(tmp_path / "data", [sample])
    out = tmp_path / json_name
    assert main(["eval", *method_args, "--dataset", f"folder:{data}", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    pfm = tmp_path / f"{sample.name}.pfm"
    assert main(["predict", *method_args, str(data / "left" / f"{sample.name}.png"),
                 str(data / "right" / f"{sample.name}.png"), "--out", str(pfm),
                 "--vis", str(tmp_path / "vis.png"), "--png16", str(tmp_path / "d16.png")]) == 0
    disparity = read_pfm(pfm)
    assert disparity.shape == sample.gt.shape
    return result, disparity, image_metrics(disparity, sample.gt, sample.noc, result["threshold"])


def test_eval_json_schema_and_predict_agree_for_sgbm(tmp_path, legacy, capsys):
    venus = legacy["Venus"]
    result, disparity, scored = _predict_then_score(tmp_path, venus, ["--method", "sgbm"], "sgbm.json")
    assert set(result) == SCHEMA and result["n_images"] == 1 and result["threshold"] == 2.0
    assert REGION_KEYS <= set(result["all"]) and REGION_KEYS <= set(result["noc"])
    (row,) = result["per_image"]
    assert row["name"] == "Venus" and set(row) == {"name", "scale", "all", "noc"} and row["scale"] == 1.0
    for region in ("all", "noc"):
        for key in REGION_KEYS:
            assert scored[region][key] == pytest.approx(row[region][key], abs=1e-9)
            assert result[region][key] == pytest.approx(row[region][key])
    assert result["all"]["bad2"] < 10.0  # SGBM on Venus: measured ~2 %
    out = capsys.readouterr().out
    assert "Venus" in out and "inputs at auto scale (1x)" in out and "value = d x 256" in out  # SGBM: full size
    # The extra outputs: a colour picture wider than the map (colour bar) and d * 256 PNG.
    vis = cv2.imread(str(tmp_path / "vis.png"))
    assert vis.shape[0] == disparity.shape[0] and vis.shape[1] > disparity.shape[1]
    np.testing.assert_allclose(read_gt(tmp_path / "d16.png", "png16", 256), disparity, atol=0.5 / 256)


def test_eval_and_predict_agree_for_an_untrained_tiny_checkpoint(tmp_path, legacy):
    from learner.models import build_model, save_checkpoint

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build_model("tiny"), {"step": 0})
    tsukuba = legacy["Tsukuba"]
    # Tsukuba is 384 x 288; cropping to 270 x 301 makes the input need padding to 32.
    rows, cols = slice(10, 280), slice(20, 321)
    crop = StereoSample("tsukuba_crop", tsukuba.left[rows, cols].copy(), tsukuba.right[rows, cols].copy(),
                        tsukuba.gt[rows, cols].copy(), tsukuba.noc[rows, cols].copy(), None)
    args = ["--model", str(ckpt), "--iters", "2", "--device", "cpu"]
    result, _, scored = _predict_then_score(tmp_path, crop, args, "tiny.json")
    assert "tiny" in result["method"] and "2 iters" in result["method"]
    (row,) = result["per_image"]
    for region in ("all", "noc"):
        for key in REGION_KEYS:
            assert scored[region][key] == pytest.approx(row[region][key], rel=1e-5, abs=1e-6)


def test_padding_to_32_replicates_and_crops_back():
    from learner.evaluate import pad_to_multiple

    images = torch.arange(2 * 3 * 5 * 7, dtype=torch.float32).reshape(2, 3, 5, 7)
    padded, (left, right, top, bottom) = pad_to_multiple(images)
    assert padded.shape == (2, 3, 32, 32) and (left + right, top + bottom) == (25, 27)
    assert torch.equal(padded[..., top:top + 5, left:left + 7], images)
    assert torch.equal(padded[..., 0, 0], images[..., 0, 0])  # replicated corner


def test_predict_folders_of_pairs(tmp_path, legacy):
    data = _write_folder(tmp_path / "pairs", [legacy["Tsukuba"], legacy["Venus"]], with_noc=False)
    (data / "right" / "Venus.png").rename(data / "right" / "unmatched.png")  # left-only: skipped
    out = tmp_path / "out"
    assert main(["predict", "--method", "sgbm", str(data / "left"), str(data / "right"),
                 "--out", str(out), "--vis", str(tmp_path / "vis")]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["Tsukuba.pfm"]
    assert (tmp_path / "vis" / "Tsukuba.png").is_file()
    scored = image_metrics(read_pfm(out / "Tsukuba.pfm"), legacy["Tsukuba"].gt)
    assert scored["all"]["bad2"] < 15.0  # measured ~4 %


def test_compare_prints_results_side_by_side(tmp_path, capsys):
    teddy = require_data("stereo", "middlebury-2014-teddy-H")
    for method in ("zero", "sgbm"):
        assert main(["eval", "--method", method, "--dataset", f"middlebury:{teddy}",
                     "--json", str(tmp_path / f"{method}.json")]) == 0
    capsys.readouterr()
    assert main(["eval", "--compare", str(tmp_path / "zero.json"), str(tmp_path / "sgbm.json")]) == 0
    out = capsys.readouterr().out
    assert "zero" in out and "sgbm" in out and "100.00" in out
    zero, sgbm = (json.loads((tmp_path / f"{m}.json").read_text()) for m in ("zero", "sgbm"))
    assert zero["noc"] is None and zero["per_image"][0]["noc"] is None  # Teddy-H has no mask
    assert f"{sgbm['all']['bad2']:.2f}" in out


def test_bad_input_gives_one_line_errors(tmp_path, legacy, capsys):
    data = _write_folder(tmp_path / "data", [legacy["Tsukuba"]])
    _one_line_error(capsys, main(["eval", "--method", "sgbm", "--dataset", "sceneflow:/x"]),
                    "unknown dataset kind 'sceneflow'")
    # Missing GT file.
    (data / "gt" / "Tsukuba.pfm").rename(tmp_path / "moved.pfm")
    _one_line_error(capsys, main(["eval", "--method", "sgbm", "--dataset", f"folder:{data}"]),
                    "ground-truth disparity file not found")
    (tmp_path / "moved.pfm").rename(data / "gt" / "Tsukuba.pfm")
    # Mismatched image sizes, in eval and in predict.
    cv2.imwrite(str(data / "right" / "Tsukuba.png"), legacy["Tsukuba"].right[:-4, :, ::-1])
    _one_line_error(capsys, main(["eval", "--method", "sgbm", "--dataset", f"folder:{data}"]),
                    "mismatched sizes")
    _one_line_error(capsys, main(["predict", "--method", "sgbm", str(data / "left" / "Tsukuba.png"),
                                  str(data / "right" / "Tsukuba.png"), "--out", str(tmp_path / "d.pfm")]),
                    "differ in size")
    _one_line_error(capsys, main(["predict", "--method", "sgbm", str(data / "left" / "Tsukuba.png"),
                                  str(data / "right" / "Tsukuba.png"), "--out", str(tmp_path / "d.pfm"),
                                  "--png16", str(tmp_path / "d.png"), "--png16-scale", "0"]), "--png16-scale 0")
    # A checkpoint of another model.
    other = tmp_path / "other.pt"
    torch.save(torch.nn.Linear(3, 2).state_dict(), other)
    _one_line_error(capsys, main(["eval", "--model", str(other), "--dataset", "motorcycle"]),
                    "not an NS-Factory stereo checkpoint")
    _one_line_error(capsys, main(["eval", "--dataset", "motorcycle"]), "--model CKPT or --method")
    _one_line_error(capsys, main(["eval", "--compare", str(other)]), "not JSON")


def test_one_scene_scores_the_same_through_every_reader_that_opens_it(tmp_path):
    """Teddy-H (half-pixel GT, 30..106 px) stored in each declared format gets identical metrics
    from every reader; before, middlebury-legacy read its PFM as an 8-bit image (EPE 201 px)."""
    teddy = require_data("stereo", "middlebury-2014-teddy-H")
    (s,) = open_dataset(f"middlebury:{teddy}")

    def layout(root, files):                       # {relative path: array or source file}
        for rel, what in files.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            if isinstance(what, np.ndarray):
                assert cv2.imwrite(str(root / rel), what)
            else:
                (root / rel).symlink_to(what)
        return root

    images = {"left": teddy / "im0.png", "right": teddy / "im1.png"}
    gt = np.nan_to_num(s.gt)                       # 0 = unknown in the integer formats
    legacy_png16 = layout(tmp_path / "legacy16", {"l.png": images["left"], "r.png": images["right"],
                                                 "gt.png": np.rint(gt * 64).astype(np.uint16)})
    (legacy_png16 / "manifest.json").write_text(json.dumps([{"scene": "Teddy", "left": "l.png", "right": "r.png",
                                                            "gt": "gt.png", "gt_format": "png16", "gt_scale": 64}]))
    legacy_gray8 = layout(tmp_path / "legacy8", {"l.png": images["left"], "r.png": images["right"],
                                                "gt.pgm": np.rint(gt * 2).astype(np.uint8)})
    (legacy_gray8 / "manifest.json").write_text(json.dumps([{"scene": "Teddy", "left": "l.png", "right": "r.png",
                                                            "gt": "gt.pgm", "gt_scale": 2, "invalid": 0}]))
    folder_pfm = layout(tmp_path / "folder", {"left/t.png": images["left"], "right/t.png": images["right"],
                                              "gt/t.pfm": teddy / "disp0GT.pfm"})
    folder_png = layout(tmp_path / "folder16", {"left/t.png": images["left"], "right/t.png": images["right"],
                                                "gt/t.png": np.rint(gt * 256).astype(np.uint16)})
    (folder_png / "gt.json").write_text('{"gt_scale": 256}')
    kitti = layout(tmp_path / "kitti", {"training/image_2/000000_10.png": images["left"],
                                        "training/image_3/000000_10.png": images["right"],
                                        "training/disp_occ_0/000000_10.png": np.rint(gt * 256).astype(np.uint16)})
    specs = [f"middlebury:{teddy}", f"eth3d:{teddy}", f"middlebury-legacy:{teddy / 'manifest.json'}",
             f"middlebury-legacy:{legacy_png16}", f"middlebury-legacy:{legacy_gray8}", f"folder:{folder_pfm}",
             f"folder:{folder_png}", f"kitti2015:{kitti}"]
    results = []
    for n, spec in enumerate(specs):
        out = tmp_path / f"{n}.json"
        assert main(["eval", "--method", "sgbm", "--dataset", spec, "--scale", "0.5", "--threshold", "2",
                     "--json", str(out)]) == 0, spec
        results.append(json.loads(out.read_text()))
    for spec, result in zip(specs, results):
        assert result["all"] == results[0]["all"] and result["noc"] is None, spec
    assert results[0]["all"]["bad2"] < 25.0               # SGBM on Teddy-H: 12.4 % at full size


def test_undeclared_or_unknown_gt_formats_are_refused(tmp_path, capsys):
    teddy = require_data("stereo", "middlebury-2014-teddy-H")
    entry = {"scene": "Teddy", "left": str(teddy / "im0.png"), "right": str(teddy / "im1.png"),
             "gt": str(teddy / "disp0GT.pfm")}
    manifest = tmp_path / "manifest.json"
    for declared, needle in (({"gt_scale": 1}, "gt_format gray8 (8-bit"),      # a PFM read as 8-bit: refused
                             ({"gt_format": "exr"}, "unknown gt_format 'exr'"),
                             ({"gt_format": "png16"}, "without a declared gt_scale")):
        manifest.write_text(json.dumps([{**entry, **declared}]))
        _one_line_error(capsys, main(["eval", "--method", "zero", "--dataset", f"middlebury-legacy:{manifest}"]),
                        needle)
    # A folder:DIR with 16-bit PNG GT and no gt.json: its scale (KITTI 256? render 64?) is not guessed.
    for sub, source in (("left", "im0.png"), ("right", "im1.png")):
        (tmp_path / "folder" / sub).mkdir(parents=True)
        (tmp_path / "folder" / sub / "t.png").symlink_to(teddy / source)
    (tmp_path / "folder" / "gt").mkdir()
    cv2.imwrite(str(tmp_path / "folder" / "gt" / "t.png"), np.full((750, 900), 64 * 40, np.uint16))
    _one_line_error(capsys, main(["eval", "--method", "zero", "--dataset", f"folder:{tmp_path / 'folder'}"]),
                    "gt.json")
