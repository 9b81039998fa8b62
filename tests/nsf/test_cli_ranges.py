"""Numeric options outside their range (--iters, --ndisp, --threshold), a path given to a dataset
that takes none, and folder `nsf predict` with a left image that has no right one: each is one
line saying what happens, never an IndexError, a silently changed value or a skipped file."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from skimage.data import stereo_motorcycle

from common.pfm import read_pfm
from learner.errors import LearnerError
from learner.export import export_model
from learner.models import build_model, save_checkpoint
from nsf.cli import main


def _run(argv: list[str], capsys) -> tuple[int, list[str]]:
    """(exit code, stderr lines) of `nsf ARGV` in-process, argparse refusals included."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("ranges") / "tiny.pt", build_model("tiny"))


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> tuple:
    """The real Motorcycle pair at 1/4 size (185x125) as left.png / right.png."""
    folder = tmp_path_factory.mktemp("pair")
    left, right, _ = stereo_motorcycle()
    paths = []
    for name, image in (("left.png", left), ("right.png", right)):
        small = cv2.resize(image, (image.shape[1] // 4, image.shape[0] // 4), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(folder / name), small[:, :, ::-1])
        paths.append(folder / name)
    return tuple(paths)


@pytest.mark.parametrize("verb", ["eval", "predict", "export"])
@pytest.mark.parametrize("iters", ["0", "-2"])
def test_iters_below_one_is_refused_with_the_range(verb, iters, checkpoint, pair, tmp_path, capsys):
    argv = {"eval": ["eval", "--model", str(checkpoint), "--dataset", "motorcycle"],
            "predict": ["predict", "--model", str(checkpoint), str(pair[0]), str(pair[1]),
                        "--out", str(tmp_path / "d.pfm")],
            "export": ["export", "--model", str(checkpoint), "--format", "torchscript",
                       "--out", str(tmp_path / "m.ts"), "--size", "64x32"]}[verb]
    code, err = _run(argv + ["--iters", iters], capsys)
    assert code == 2 and len(err) == 1, err
    assert f"--iters: '{iters}': must be a whole number >= 1" in err[0]
    assert not list(tmp_path.iterdir())


def test_export_bakes_the_iterations_it_is_given(checkpoint, tmp_path):
    model = build_model("tiny")
    with pytest.raises(LearnerError, match="iters 0: must be >= 1"):
        export_model(model, "torchscript", tmp_path / "zero.ts", 32, 64, iters=0)
    assert not list(tmp_path.iterdir())
    report = export_model(model, "torchscript", tmp_path / "one.ts", 32, 64, iters=1)
    assert report.iters == 1
    left, right = torch.full((1, 3, 32, 64), 90.0), torch.full((1, 3, 32, 64), 30.0)
    with torch.no_grad():
        one = model(left, right, iters=1)[-1]
        assert float((torch.jit.load(str(report.path))(left, right) - one).abs().max()) < 1e-4


@pytest.mark.parametrize("ndisp", ["-16", "0", "7", "40"])
def test_sgbm_search_range_must_be_a_positive_multiple_of_16(ndisp, pair, tmp_path, capsys):
    code, err = _run(["predict", "--method", "sgbm", str(pair[0]), str(pair[1]), "--out", str(tmp_path / "d.pfm"),
                      "--ndisp", ndisp], capsys)
    assert code == 2 and len(err) == 1, err
    assert f"--ndisp: '{ndisp}': must be a multiple of 16 >= 16" in err[0]
    assert not (tmp_path / "d.pfm").exists()


def test_sgbm_search_range_is_used_and_refused_for_a_network(pair, checkpoint, tmp_path, capsys):
    code, _ = _run(["predict", "--method", "sgbm", str(pair[0]), str(pair[1]), "--out", str(tmp_path / "d.pfm"),
                    "--ndisp", "32"], capsys)
    assert code == 0
    disparity = read_pfm(tmp_path / "d.pfm")
    assert disparity.shape == (125, 185) and 5 < float(np.nanmax(disparity)) < 32
    code, err = _run(["predict", "--model", str(checkpoint), str(pair[0]), str(pair[1]),
                      "--out", str(tmp_path / "n.pfm"), "--ndisp", "32"], capsys)
    assert code == 2 and len(err) == 1 and "--ndisp 32" in err[0] and "--method sgbm" in err[0], err
    assert not (tmp_path / "n.pfm").exists()


@pytest.mark.parametrize("threshold", ["-1", "0", "nan", "inf"])
def test_eval_threshold_must_be_positive(threshold, tmp_path, capsys):
    code, err = _run(["eval", "--method", "zero", "--dataset", "motorcycle", "--threshold", threshold,
                      "--json", str(tmp_path / "r.json")], capsys)
    assert code == 2 and len(err) == 1, err
    assert f"--threshold: '{threshold}': must be a number > 0" in err[0]
    assert not (tmp_path / "r.json").exists()


def test_a_path_given_to_the_built_in_motorcycle_set_is_refused(tmp_path, capsys):
    code, err = _run(["eval", "--method", "zero", "--dataset", f"motorcycle:{tmp_path}"], capsys)
    assert code == 2 and len(err) == 1, err
    assert "motorcycle takes no path" in err[0] and str(tmp_path) in err[0]
    code, _ = _run(["eval", "--method", "zero", "--dataset", "motorcycle", "--json", str(tmp_path / "r.json")],
                   capsys)
    assert code == 0 and (tmp_path / "r.json").is_file()


def test_folder_predict_names_the_left_images_it_skips(pair, tmp_path, capsys):
    left, right, out = tmp_path / "left", tmp_path / "right", tmp_path / "out"
    left.mkdir()
    right.mkdir()
    for name in ("a.png", "b.png", "c.png"):
        (left / name).write_bytes(pair[0].read_bytes())
    (right / "a.png").write_bytes(pair[1].read_bytes())
    code, err = _run(["predict", "--method", "sgbm", str(left), str(right), "--out", str(out)], capsys)
    assert code == 0
    warnings = [line for line in err if line.startswith("warning:")]
    assert len(warnings) == 1, err
    assert "2 of 3 left images" in warnings[0] and "b.png, c.png" in warnings[0] and str(right) in warnings[0]
    assert sorted(p.name for p in out.iterdir()) == ["a.pfm"]
