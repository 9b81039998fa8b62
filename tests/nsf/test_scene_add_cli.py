"""`nsf scene add` / `nsf scene list` through nsf.cli.main: bad inputs give one line, exit 2,
and never touch an existing scene."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from conftest import require_data

from nsf.cli import main


def _add(capsys, ws, *argv) -> tuple[int, str, str]:
    code = main(["--workspace", str(ws), "scene", "add", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(capsys, ws, *argv) -> str:
    code, _, err = _add(capsys, ws, *argv)
    assert code == 2
    # the SfM stages' progress lines (factory/scenes/capture.py) come first; then one error line, the last
    lines = [line for line in err.strip().splitlines() if not line.startswith("SfM: ")]
    assert len(lines) == 1 and lines[0].startswith("nsf: error: ") and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == lines[0], err
    return lines[0]


def _snapshot(root) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def existing(tmp_path, capsys):
    """A workspace holding scene 'fern' (LLFF import, 3 views), and its file snapshot."""
    fern = require_data("scenes", "fern")
    ws = tmp_path / "ws"
    code, out, _ = _add(capsys, ws, fern, "--name", "fern", "--max-images", 3)
    assert code == 0 and "from llff" in out and "3 images 504x378" in out
    return ws, _snapshot(ws / "scenes" / "fern")


def _noise_folder(path, count=4):
    path.mkdir()
    rng = np.random.default_rng(0)
    for i in range(count):
        cv2.imwrite(str(path / f"{i}.png"), rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
    return path


def test_folder_errors(tmp_path, capsys):
    ws = tmp_path / "ws"
    (tmp_path / "empty").mkdir()
    assert "empty folder" in _one_line_error(capsys, ws, tmp_path / "empty", "--name", "a")
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "readme.txt").write_text("x")
    (docs / "table.csv").write_text("1,2")
    assert "no JPG/PNG images among its 2 file(s)" in _one_line_error(capsys, ws, docs, "--name", "a")
    two = _noise_folder(tmp_path / "two", count=2)
    assert "2 usable image(s)" in _one_line_error(capsys, ws, two, "--name", "a")
    assert "no such file" in _one_line_error(capsys, ws, tmp_path / "missing", "--name", "a")
    assert "--camera-model fisheye9: unknown" in _one_line_error(capsys, ws, docs, "--name", "a", "--camera-model", "fisheye9")
    assert not (ws / "scenes").exists() or not any((ws / "scenes").iterdir())


def test_unregistrable_noise_images(tmp_path, capsys):
    ws = tmp_path / "ws"
    line = _one_line_error(capsys, ws, _noise_folder(tmp_path / "noise"), "--name", "noise")
    assert "could not register any of the 4 images" in line
    assert list((ws / "scenes").iterdir()) == []                 # no temporary folder left


def test_existing_scene_is_never_overwritten_by_a_failed_add(existing, tmp_path, capsys):
    ws, before = existing
    fern = require_data("scenes", "fern")
    line = _one_line_error(capsys, ws, fern, "--name", "fern")
    assert "exists; pass --force" in line
    # With --force, a failing source still leaves the old scene as it was.
    noise = _noise_folder(tmp_path / "noise")
    assert "could not register" in _one_line_error(capsys, ws, noise, "--name", "fern", "--force")
    assert _snapshot(ws / "scenes" / "fern") == before
    assert [p.name for p in (ws / "scenes").iterdir()] == ["fern"]
    # A successful --force replaces it.
    code, out, _ = _add(capsys, ws, fern, "--name", "fern", "--max-images", 4, "--force")
    assert code == 0 and len(json.loads((ws / "scenes" / "fern" / "scene.json").read_text())["frames"]) == 4


def test_transforms_with_missing_files(tmp_path, capsys):
    fox = require_data("scenes", "fox")
    capture = tmp_path / "fox"
    (capture / "images").mkdir(parents=True)
    shutil.copy(fox / "transforms.json", capture)
    for p in sorted((fox / "images").glob("*.jpg"))[:10]:
        shutil.copy(p, capture / "images")
    line = _one_line_error(capsys, tmp_path / "ws", capture / "transforms.json", "--name", "fox")
    assert "57 of 67 frame images missing" in line


def test_cameras_json_capture_and_its_errors(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["scene", "add", "--help"])
    assert "cameras.json of known cameras" in " ".join(capsys.readouterr().out.split())   # argparse wraps lines
    fountain = require_data("scenes", "fountain-P11")
    code, out, _ = _add(capsys, tmp_path / "ws", fountain, "--name", "f", "--max-images", 3)
    assert code == 0 and "from cameras" in out and "3 images 768x512" in out
    capture = tmp_path / "fountain"
    shutil.copytree(fountain / "images", capture / "images")
    meta = json.loads((fountain / "cameras.json").read_text())
    del meta["cameras"][4]["R_cam_to_world"]
    (capture / "cameras.json").write_text(json.dumps(meta))
    line = _one_line_error(capsys, tmp_path / "ws", capture, "--name", "bad")
    assert f"{capture / 'cameras.json'}: cameras[4] lacks R_cam_to_world" in line


@pytest.mark.slow
def test_image_folder_with_corrupt_non_image_and_unregistrable_files(tmp_path, capsys):
    fountain = require_data("scenes", "fountain-P11", "images")
    photos = tmp_path / "photos"
    photos.mkdir()
    for p in sorted(fountain.glob("*.jpg"))[3:8]:
        shutil.copy(p, photos)
    data = (photos / "0005.jpg").read_bytes()
    (photos / "0005.jpg").write_bytes(data[: len(data) // 3])      # truncated download
    (photos / "notes.txt").write_text("shot at noon")
    cv2.imwrite(str(photos / "9999.png"), np.random.default_rng(0).integers(0, 255, (512, 768, 3), dtype=np.uint8))
    ws = tmp_path / "ws"
    code, out, err = _add(capsys, ws, photos, "--name", "fountain", "--downscale", 2)
    assert code == 0, err
    assert "skipped 1 corrupt image(s) (0005.jpg)" in err and "skipped 1 non-image file(s) (notes.txt)" in err
    assert "registered 4 of 5 images; left out 9999.png" in err
    assert "from images" in out and "4 images" in out and "registered 4/5" in out
    scene = json.loads((ws / "scenes" / "fountain" / "scene.json").read_text())
    assert [f["source_name"] for f in scene["frames"]] == ["0003.jpg", "0004.jpg", "0006.jpg", "0007.jpg"]
    assert scene["sfm"]["registered"] == 4 and scene["sfm"]["total"] == 5
    assert sorted(p.name for p in (ws / "scenes" / "fountain" / "images").iterdir()) == ["0003.jpg", "0004.jpg", "0006.jpg", "0007.jpg"]
    assert main(["--workspace", str(ws), "scene", "list"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:2] == ["scene", "images"] and table[1].split()[:2] == ["fountain", "4"]
    assert "4/5" in table[1] and table[1].split()[-2:] == ["no", "-"]


def test_a_folder_of_mixed_sizes_reports_each_size_and_what_was_done(tmp_path, capsys):
    """SfM gives each image its own camera when sizes differ, and undistortion then crops each
    camera's images to a size of its own: the summary line counts the photos of each size as
    posed (WIDTHxHEIGHT) and says what became of them, instead of naming the first image's size."""
    fountain = require_data("scenes", "fountain-P11", "images")
    photos = tmp_path / "photos"
    photos.mkdir()
    for k, p in enumerate(sorted(fountain.glob("*.jpg"))[3:8]):
        image = cv2.imread(str(p))
        if k % 2:                                                  # two of the five at 3/4 size
            image = cv2.resize(image, (image.shape[1] * 3 // 4, image.shape[0] * 3 // 4), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(photos / p.name), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (bh, bw), (sh, sw) = (cv2.imread(str(photos / name)).shape[:2] for name in ("0003.jpg", "0004.jpg"))
    ws = tmp_path / "ws"
    code, out, err = _add(capsys, ws, photos, "--name", "mixed", "--downscale", 2)
    assert code == 0, err
    assert (f"5 images of 2 sizes (3 at {bw // 2}x{bh // 2}, 2 at {sw // 2}x{sh // 2}; SfM: one camera per image; "
            f"undistorted to ") in out
    scene = json.loads((ws / "scenes" / "mixed" / "scene.json").read_text())
    assert scene["sfm"]["registered"] == 5
    assert scene["sfm"]["posed_sizes"] == [{"width": bw // 2, "height": bh // 2, "images": 3},
                                           {"width": sw // 2, "height": sh // 2, "images": 2}]
    stored = sorted({(f["width"], f["height"]) for f in scene["frames"]}, key=lambda wh: wh[0] * wh[1])
    for f in scene["frames"]:                                      # the stored files have those sizes
        h, w = cv2.imread(str(ws / "scenes" / "mixed" / f["file"])).shape[:2]
        assert (w, h) == (f["width"], f["height"]) and w <= bw // 2 and h <= bh // 2
    undistorted = (f"{len(stored)} sizes: from {stored[0][0]}x{stored[0][1]} to {stored[-1][0]}x{stored[-1][1]}"
                   if len(stored) > 4 else f"{len(stored)} sizes")
    assert f"; undistorted to {undistorted}" in out
    assert "each image fitted and rendered at its own size and intrinsics), registered 5/5" in out
