"""Small captures: `nsf scene add` warns in one line when a capture has fewer posed images than
the README advises (30-150), except for a scene given as procedural; benchmarks/nerf.py --views
fits a capture on a few of its views, the measurement behind few-view settings."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import require_data

from factory.errors import FactoryError
from factory.nerf.views import split_views
from factory.scene import Scene
from factory.scenes.synth import make_scene
from nsf.cli import main

ADVISED_IMAGES = 30          # README, "Using your own captures": 30-150 sharp photos


def _add(capsys, ws, *argv) -> tuple[int, str, str]:
    code = main(["--workspace", str(ws), "scene", "add", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _llff_folder(path, count: int):
    """An LLFF folder of `count` small textured photos from cameras on a line, all facing +z."""
    (path / "images").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = []
    for i in range(count):
        cv2.imwrite(str(path / "images" / f"{i:03d}.png"), rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
        R = np.stack([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], axis=1)   # LLFF down, right, back
        pose = np.concatenate([R, [[0.01 * i], [0.0], [0.0]], [[24.0], [32.0], [30.0]]], axis=1)
        rows.append(np.concatenate([pose.reshape(-1), [1.0, 10.0]]))
    np.save(path / "poses_bounds.npy", np.array(rows))
    return path


def test_few_images_warn_in_one_line_and_enough_do_not(tmp_path, capsys):
    fern = require_data("scenes", "fern")
    ws = tmp_path / "ws"
    code, out, err = _add(capsys, ws, fern, "--name", "three", "--max-images", 3)
    assert code == 0 and "3 images 504x378" in out
    warnings = [line for line in err.splitlines() if line.startswith("nsf: warning: ")]
    assert warnings == [f"nsf: warning: 3 posed images, fewer than the {ADVISED_IMAGES}-150 advised: a NeRF of few "
                        f"views renders new viewpoints poorly (see the held-out PSNR of `nsf scene fit`); "
                        f"add overlapping photos"]
    code, out, err = _add(capsys, ws, fern, "--name", "room", "--max-images", 3, "--kind", "procedural")
    assert code == 0 and "capture kind procedural" in out and "warning" not in err     # a synthetic room
    enough = _llff_folder(tmp_path / "line", ADVISED_IMAGES)
    code, out, err = _add(capsys, ws, enough, "--name", "enough")
    assert code == 0 and f"{ADVISED_IMAGES} images 32x24" in out and "warning" not in err, err
    fewer = _llff_folder(tmp_path / "short", ADVISED_IMAGES - 1)
    code, out, err = _add(capsys, ws, fewer, "--name", "fewer")
    assert code == 0 and f"nsf: warning: {ADVISED_IMAGES - 1} posed images, fewer than" in err


def _nerf_benchmark():
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "nerf.py"
    spec = importlib.util.spec_from_file_location("nerf_benchmark", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_nerf_benchmark_fits_few_views_against_the_whole_captures_held_out_views(tmp_path):
    """benchmarks/nerf.py --views N (the few-view measurement): N evenly spaced training views
    of the capture, held out against the views the whole capture holds out."""
    bench = _nerf_benchmark()
    assert bench.parse_args(["--real", "--views", "8"]).views == 8
    scene = make_scene(tmp_path / "room", "room", layout="room", n_views=19, width=32, height=24, seed=1)
    names = [f.source_name for f in scene.frames]
    train, held = split_views(19, 8)
    with pytest.raises(FactoryError, match="--views 17: room trains on 16 views; give 1 to 16"):
        bench.subsample_views(scene.root, 17, 8)
    made = bench.subsample_views(scene.root, 8, 8)
    small = Scene.load(scene.root)
    small_train, small_held = split_views(len(small.frames), 8)
    assert len(small_train) == 8 and len(small_held) == 2
    assert made == {"views": 8, "heldout_source_names": [names[held[0]], names[held[1]]]}
    kept = [small.frames[i].source_name for i in small_train]
    assert kept == [names[train[i]] for i in (0, 2, 4, 6, 9, 11, 13, 15)]        # evenly spaced over 16
