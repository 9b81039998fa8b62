"""Importers (transforms.json, LLFF, COLMAP model) against SfM on the same real images."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pycolmap
import pytest
from conftest import require_data

from factory.align import pose_errors
from factory.capture import pose_image_folder
from factory.images import read_image
from factory.importers import import_colmap, import_llff, import_transforms
from factory.scene import Scene


def _median_rotation_error(a: Scene, b: Scene) -> float:
    """Median rotation error (deg) of a's frames against b's same-named frames, after alignment."""
    ref = {f.source_name: f.cam_from_world for f in b.frames}
    names = [f.source_name for f in a.frames]
    _, rot, _ = pose_errors(a.poses, np.stack([ref[n] for n in names]))
    return float(np.median(rot))


@pytest.fixture(scope="module")
def fox_sfm(tmp_path_factory):
    """SfM scene of 20 evenly spaced fox frames, and its work folder (COLMAP model + images)."""
    folder = require_data("scenes", "fox", "images")
    tmp = tmp_path_factory.mktemp("fox")
    scene, _ = pose_image_folder(folder, tmp / "scene", "fox", tmp / "work", max_images=20)
    return scene, tmp / "work"


@pytest.mark.slow
def test_fox_transforms_import_agrees_with_sfm(fox_sfm, tmp_path):
    fox = require_data("scenes", "fox")
    sfm, _ = fox_sfm
    imported = import_transforms(fox / "transforms.json", tmp_path / "t", "fox")
    assert len(imported.frames) == 67 and imported.sfm is None
    assert sfm.sfm["registered"] == 20
    assert _median_rotation_error(sfm, imported) < 2.0


def test_transforms_import_reads_intrinsics_and_undistorts(tmp_path):
    fox = require_data("scenes", "fox")
    scene = import_transforms(fox / "transforms.json", tmp_path / "t", "fox", max_images=4)
    meta = json.loads((fox / "transforms.json").read_text())
    f = scene.frames[0]
    assert (f.width, f.height) == (270, 480)
    assert np.allclose(f.K, [[meta["fl_x"], 0, meta["cx"]], [0, meta["fl_y"], meta["cy"]], [0, 0, 1]])
    original = read_image(fox / "images" / f.source_name)
    diff = np.abs(scene.load_image(0).astype(int) - original.astype(int)).mean()
    assert diff > 0.5                                  # k1/k2 non-zero: the images were undistorted
    # The OpenGL -> OpenCV flip: camera z axes point towards the cameras' common look-at point.
    C = np.stack([fr.camera_center for fr in scene.frames])
    forward = scene.poses[:, 2, :3]
    assert np.all(np.einsum("ni,ni->n", -C, forward) > 0)
    half = import_transforms(fox / "transforms.json", tmp_path / "h", "fox", downscale=2, max_images=3)
    assert (half.frames[0].width, half.frames[0].height) == (135, 240)
    assert np.allclose(half.frames[0].K[:2], f.K[:2] / 2)


@pytest.mark.slow
def test_fern_llff_import_matches_sfm(tmp_path):
    fern = require_data("scenes", "fern")
    imported = import_llff(fern, tmp_path / "llff", "fern")
    assert len(imported.frames) == 20
    f = imported.frames[0]
    assert (f.width, f.height) == (504, 378)
    assert np.allclose(f.K, [[3260.526 / 8, 0, 252], [0, 3260.526 / 8, 189], [0, 0, 1]], atol=1e-3)
    assert 0 < imported.near < imported.far
    sfm, _ = pose_image_folder(fern / "images_8", tmp_path / "sfm", "fern", tmp_path / "work", max_images=12)
    assert sfm.sfm["registered"] == 12
    assert _median_rotation_error(sfm, imported) < 2.0


def test_colmap_model_import_keeps_the_model_poses(fox_sfm, tmp_path):
    sfm, work = fox_sfm
    project = tmp_path / "project"
    shutil.copytree(work / "input", project / "images")
    model = project / "sparse" / "0"
    model.mkdir(parents=True)
    rec = pycolmap.Reconstruction(work / "sparse" / "0")
    rec.write_text(model)                               # the .txt flavour of a COLMAP model
    scene = import_colmap(project, tmp_path / "scene", "fox", tmp_path / "w")
    assert [f.source_name for f in scene.frames] == [f.source_name for f in sfm.frames]
    assert np.allclose(scene.poses, sfm.poses, atol=1e-6)
    assert scene.sfm == pytest.approx(sfm.sfm) and scene.near == pytest.approx(sfm.near)


def test_add_scene_detects_the_kind_and_replaces_only_on_success(tmp_path):
    """The library behind `nsf scene add`, the job's capture entries and the demo."""
    from factory.errors import FactoryError
    from factory.scene_import import ImportOptions, add_scene
    fern = require_data("scenes", "fern")
    scenes = tmp_path / "scenes"
    added = add_scene(fern, scenes, "fern", ImportOptions(max_images=3))
    assert added.kind == "llff" and added.root == scenes / "fern" and added.warnings == ()
    assert len(added.scene.frames) == 3 and added.scene.root == added.root
    assert Scene.load(scenes / "fern").frames[0].file == added.scene.frames[0].file
    before = (scenes / "fern" / "scene.json").read_bytes()
    with pytest.raises(FactoryError, match="exists; pass --force"):
        add_scene(fern, scenes, "fern")
    noise = tmp_path / "noise"
    noise.mkdir()
    for i, img in enumerate(np.random.default_rng(0).integers(0, 255, (4, 120, 160, 3), dtype=np.uint8)):
        cv2.imwrite(str(noise / f"{i}.png"), img)
    with pytest.raises(FactoryError, match="could not register"):
        add_scene(noise, scenes, "fern", ImportOptions(force=True))
    assert (scenes / "fern" / "scene.json").read_bytes() == before and [p.name for p in scenes.iterdir()] == ["fern"]
    with pytest.raises(FactoryError, match="--downscale 0"):
        add_scene(fern, scenes, "other", ImportOptions(downscale=0))
    replaced = add_scene(fern, scenes, "fern", ImportOptions(max_images=4, force=True))
    assert len(replaced.scene.frames) == 4 and [p.name for p in scenes.iterdir()] == ["fern"]
