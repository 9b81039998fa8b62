"""`nsf eval` / `nsf predict` end to end on real Middlebury pairs, through nsf.cli.main."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from conftest import require_data

from learner.datasets import StereoSample, open_dataset
from learner.metrics import image_metrics
from learner.pfm import read_pfm, read_png16, write_pfm
from nsf.cli import main

SCHEMA = {"dataset", "method", "n_images", "threshold", "all", "noc", "per_image", "seconds_per_image"}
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
    assert row["name"] == "Venus" and set(row) == {"name", "all", "noc"}
    for region in ("all", "noc"):
        for key in REGION_KEYS:
            assert scored[region][key] == pytest.approx(row[region][key], abs=1e-9)
            assert result[region][key] == pytest.approx(row[region][key])
    assert result["all"]["bad2"] < 10.0  # SGBM on Venus: measured ~2 %
    assert "Venus" in capsys.readouterr().out
    # The extra outputs: a colour picture wider than the map (colour bar) and d * 256 PNG.
    vis = cv2.imread(str(tmp_path / "vis.png"))
    assert vis.shape[0] == disparity.shape[0] and vis.shape[1] > disparity.shape[1]
    np.testing.assert_allclose(read_png16(tmp_path / "d16.png"), disparity, atol=0.5 / 256)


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
    # A checkpoint of another model.
    other = tmp_path / "other.pt"
    torch.save(torch.nn.Linear(3, 2).state_dict(), other)
    _one_line_error(capsys, main(["eval", "--model", str(other), "--dataset", "motorcycle"]),
                    "not an NS-Factory stereo checkpoint")
    _one_line_error(capsys, main(["eval", "--dataset", "motorcycle"]), "--model CKPT or --method")
    _one_line_error(capsys, main(["eval", "--compare", str(other)]), "not JSON")
