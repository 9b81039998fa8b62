"""`nsf scene render`: the fixed-dataset layout, index.csv, and disparity/AO files that read
back to the rendered values (nsf/commands/scene_render.py)."""
from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from common.pfm import read_pfm
from factory.scenes.synth import load_depth, make_scene
from learner.datasets import open_dataset
from nsf.cli import main


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    make_scene(ws / "scenes" / "box", "box", layout="room", n_views=4, width=40, height=32, seed=2)
    return ws


def read_index(out):
    with (out / "index.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_paper_mode_writes_the_layout_and_exact_disparities(workspace, tmp_path):
    out = tmp_path / "data"
    sets = ["baseline_mode=paper", "baselines=[0.1,0.05]", "height=32", "width=40",
            "poses.jitter=0", "poses.interpolate=0", "focal_scale=[1,1]", "random_crop=false"]
    argv = ["--workspace", str(workspace), "scene", "render", "box", "--out", str(out), "--count", "4",
            "--renderer", "exact"] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 0
    rows = read_index(out)
    assert len(rows) == 4 and list(rows[0]) == ["left", "center", "right", "disparity", "ao",
                                                  "baseline", "fx", "scene", "disparity_scale"]
    depths = [load_depth(workspace / "scenes" / "box", i) for i in range(4)]
    for n, row in enumerate(rows):
        b = float(row["baseline"])
        assert row["scene"] == "box" and b in (0.1, 0.05)
        for key in ("left", "center", "right", "disparity", "ao"):
            assert row[key] == f"box/{b:g}/{key}/{n:06d}.png"
        center = cv2.imread(str(out / row["center"]))
        assert center.shape == (32, 40, 3) and center.dtype == np.uint8
        png = cv2.imread(str(out / row["disparity"]), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (32, 40)
        pfm = read_pfm(out / row["disparity"].replace(".png", ".pfm"))
        assert row["disparity_scale"] == "64"                          # the paper's format, declared
        np.testing.assert_allclose(png / 64.0, pfm, atol=0.5 / 64 + 1e-6)
        # Training viewpoint without scale or crop: d = b fx / z of one frame's exact depth.
        errors = [np.abs(pfm - b * float(row["fx"]) / z).max() for z in depths]
        assert min(errors) < 1e-3 * pfm.max()
        ao = cv2.imread(str(out / row["ao"]), cv2.IMREAD_UNCHANGED)
        assert ao.dtype == np.uint16 and (ao == 65535).all()          # closed scene: AO = 1


def test_disparity_mode_folder_and_appending_runs(workspace, tmp_path):
    out = tmp_path / "data"
    base = ["--workspace", str(workspace), "scene", "render", "box", "--out", str(out), "--renderer", "exact",
            "--set", "height=16", "--set", "width=20", "--set", "disparity_range=[1,5]"]
    assert main(base + ["--count", "2"]) == 0
    assert main(base + ["--count", "2"]) == 0
    rows = read_index(out)
    assert [r["center"] for r in rows] == [f"box/d1-5/center/{n:06d}.png" for n in range(4)]
    assert len({r["baseline"] for r in rows}) == 4                     # the second run drew new samples
    for r in rows:
        pfm = read_pfm(out / r["disparity"].replace(".png", ".pfm"))
        assert pfm.shape == (16, 20) and 1.0 - 1e-3 <= np.median(pfm) <= 5.0 + 1e-3


def test_bad_input_exits_non_zero_with_one_line(workspace, tmp_path, capsys):
    out = tmp_path / "data"
    base = ["--workspace", str(workspace), "scene", "render"]
    assert main(base + ["nope", "--out", str(out), "--count", "1", "--renderer", "exact"]) == 2
    assert "no scene.json" in capsys.readouterr().err and not out.exists()
    assert main(base + ["box", "--out", str(out), "--count", "1", "--set", "hieght=3"]) == 2
    assert "--set hieght=3: unknown key" in capsys.readouterr().err
    assert main(base + ["box", "--out", str(out), "--count", "0", "--renderer", "exact"]) == 2
    assert "--count 0" in capsys.readouterr().err
    out.mkdir()
    (out / "index.csv").write_text("a,b\n1,2\n")
    assert main(base + ["box", "--out", str(out), "--count", "1", "--renderer", "exact"]) == 2
    assert "not an index written by" in capsys.readouterr().err
    assert (out / "index.csv").read_text() == "a,b\n1,2\n"


def test_rendered_set_reads_back_at_its_declared_scale_and_undeclared_is_refused(workspace, tmp_path, capsys):
    out = tmp_path / "data"
    argv = ["--workspace", str(workspace), "scene", "render", "box", "--out", str(out), "--count", "2",
            "--renderer", "exact", "--set", "height=16", "--set", "width=20", "--set", "disparity_range=[1,5]"]
    assert main(argv) == 0
    rows = read_index(out)
    samples = open_dataset(f"render:{out}")
    assert [s.name for s in samples] == [f"box/{n:06d}" for n in range(2)]
    for sample, row in zip(samples, rows):
        written = read_pfm(out / row["disparity"].replace(".png", ".pfm"))      # the float disparity written
        np.testing.assert_allclose(sample.gt, written, atol=0.5 / 64 + 1e-6)   # x64 PNG, read at x64
        center = cv2.imread(str(out / row["center"]))[:, :, ::-1]
        assert np.array_equal(sample.left, center) and sample.noc is None
    # An index that does not declare the scale (a set from before the column) is refused, not guessed.
    with (out / "index.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(rows[0])[:-1])
        writer.writerows([list(r.values())[:-1] for r in rows])
    capsys.readouterr()
    assert main(["eval", "--method", "zero", "--dataset", f"render:{out}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "declares no disparity_scale" in err[0]
    assert main(argv) == 2                                     # and appending to it is refused too
    assert "older nsf scene render" in capsys.readouterr().err


def test_disparity_beyond_the_png_range_reads_back_unknown_not_clipped(tmp_path):
    from factory.triplets.config import TripletConfig
    from nsf.commands.scene_render import INDEX_COLUMNS, write_triplet
    disparity = np.array([[2.5, 1023.0], [1100.0, 40.25]], dtype=np.float32)   # 1100 px > 65535 / 64
    image = np.zeros((2, 2, 3), np.uint8)
    record = {"left": image, "center": image, "right": image, "disparity": disparity,
              "ao": np.ones((2, 2), np.float16),
              "meta": {"scene": "s", "baseline": 0.1, "K": [[100.0, 0, 1], [0, 100.0, 1], [0, 0, 1]]}}
    row = write_triplet(tmp_path, 0, record, TripletConfig(baseline_mode="paper"))
    with (tmp_path / "index.csv").open("w", newline="") as f:
        csv.writer(f).writerows([INDEX_COLUMNS, row])
    (sample,) = open_dataset(f"render:{tmp_path}")
    np.testing.assert_array_equal(sample.gt, [[2.5, 1023.0], [np.nan, 40.25]])
