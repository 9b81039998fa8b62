"""Importers (transforms.json, LLFF, COLMAP model) against SfM on the same real images; the
cameras.json importer against the file's own cameras and projections."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pycolmap
import pytest
from conftest import require_data

from factory.scenes.align import pose_errors
from factory.scenes.capture import pose_image_folder
from factory.scenes.images import read_image
from factory.errors import FactoryError
from factory.scenes.importers import import_cameras, import_colmap, import_llff, import_transforms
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


def test_a_transforms_import_takes_its_bounds_and_centre_from_triangulated_points(tmp_path):
    """transforms.json gives cameras but no points: the importer triangulates the images, so
    near/far are the fox's depths (without points they were the defaults 0.05 / 2.5) and the
    scene's origin is the fox, which every frame shows."""
    scene = import_transforms(require_data("scenes", "fox") / "transforms.json", tmp_path / "t", "fox")
    assert 0.2 < scene.near < 0.6 < 1.0 < scene.far < 2.0
    centre = np.array([[f.K @ f.cam_from_world[:, 3], [f.width, f.height, 0]] for f in scene.frames])   # [N,2,3]
    inside = (centre[:, 0, 2] > 0) & np.all((centre[:, 0, :2] / centre[:, 0, 2:] >= 0)
                                            & (centre[:, 0, :2] / centre[:, 0, 2:] <= centre[:, 1, :2]), axis=1)
    assert inside.mean() >= 0.9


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
    assert scene.sfm.pop("posed_sizes") == sfm.sfm.pop("posed_sizes")             # a list: approx takes flat dicts
    assert scene.sfm == pytest.approx(sfm.sfm) and scene.near == pytest.approx(sfm.near)


def test_add_scene_detects_the_kind_and_replaces_only_on_success(tmp_path):
    """The library behind `nsf scene add`, the job's capture entries and the demo."""
    from factory.errors import FactoryError
    from factory.scenes.scene_import import ImportOptions, add_scene
    fern = require_data("scenes", "fern")
    scenes = tmp_path / "scenes"
    added = add_scene(fern, scenes, "fern", ImportOptions(max_images=3))
    assert added.kind == "llff" and added.root == scenes / "fern"
    assert [w.split(",")[0] for w in added.warnings] == ["3 posed images"]      # fewer than the README advises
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


def _file_cameras(folder) -> dict:
    """source image name -> (K, R_cam_to_world, C) of the folder's cameras.json."""
    cams = json.loads((folder / "cameras.json").read_text())["cameras"]
    keys = ("K", "R_cam_to_world", "C")
    return {c["image"].split("/")[-1]: tuple(np.asarray(c[k], dtype=np.float64) for k in keys) for c in cams}


def test_cameras_json_import_keeps_the_known_cameras(tmp_path):
    fountain = require_data("scenes", "fountain-P11")
    scene = import_cameras(fountain / "cameras.json", tmp_path / "s", "fountain", max_images=5)
    known = _file_cameras(fountain)
    names = [f.source_name for f in scene.frames]
    assert names == ["0000.jpg", "0002.jpg", "0005.jpg", "0008.jpg", "0010.jpg"] and scene.sfm is None
    scale, shift = scene.to_source["scale"], np.asarray(scene.to_source["translation"])
    assert np.allclose(scene.to_source["rotation"], np.eye(3))
    for f in scene.frames:
        K, R, C = known[f.source_name]
        assert (f.width, f.height) == (768, 512) and np.allclose(f.K, K)
        # The similarity back to the file (R has 6 digits: R R^T = I to ~1e-6, centres ~20 m away).
        assert np.allclose(scale * f.camera_center + shift, C, atol=1e-4)
        assert np.allclose(f.cam_from_world[:, :3], R.T, atol=1e-12)
    # Project the centre of camera j, and a point 8 m ahead of it (on the fountain's wall), into
    # camera i: the scene's camera against the file's P = K [R^T | -R^T C] (the similarity
    # leaves pixels unchanged).
    for i, j in ((0, 1), (1, 0), (2, 4), (4, 3)):
        K, R, C = known[names[i]]
        _, R_j, C_j = known[names[j]]
        for X in (C_j, C_j + 8.0 * R_j[:, 2]):
            seen = K @ np.concatenate([R.T, -(R.T @ C)[:, None]], axis=1) @ np.append(X, 1.0)
            fi = scene.frames[i]
            mine = fi.K @ (fi.cam_from_world @ np.append((X - shift) / scale, 1.0))
            assert np.allclose(mine[:2] / mine[2], seen[:2] / seen[2], atol=1e-6)
        assert seen[2] > 0 and np.all(np.abs(seen[:2] / seen[2]) < 2000)             # the wall point: in front
    # The axes are right: SIFT matches between two stored images lie on the epipolar lines of
    # the imported cameras (reading R as world-to-camera gives 13-39 px, ../shared/data/README.md).
    a, b = scene.frames[0], scene.frames[1]
    R_ab = b.cam_from_world[:, :3] @ a.cam_from_world[:, :3].T                  # camera a -> camera b
    t_ab = b.cam_from_world[:, 3] - R_ab @ a.cam_from_world[:, 3]
    tx = np.array([[0, -t_ab[2], t_ab[1]], [t_ab[2], 0, -t_ab[0]], [-t_ab[1], t_ab[0], 0]])
    F = np.linalg.inv(b.K).T @ tx @ R_ab @ np.linalg.inv(a.K)
    sift = cv2.SIFT_create(2000)
    grays = [cv2.cvtColor(scene.load_image(k), cv2.COLOR_RGB2GRAY) for k in (0, 1)]
    (ka, da), (kb, db) = (sift.detectAndCompute(g, None) for g in grays)
    good = [m for m, n in cv2.BFMatcher().knnMatch(da, db, k=2) if m.distance < 0.7 * n.distance]
    xa = np.array([ka[m.queryIdx].pt for m in good]) + 0.5                         # pixel centres at u + 0.5
    xb = np.array([kb[m.trainIdx].pt for m in good]) + 0.5
    ha, hb = np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))]
    Fa, Fb = ha @ F.T, hb @ F                                                       # [M,3] epipolar lines
    sampson = np.einsum("mi,mi->m", hb, Fa) ** 2 / (Fa[:, :2] ** 2 + Fb[:, :2] ** 2).sum(axis=1)
    assert len(good) > 100 and np.median(np.sqrt(sampson)) < 0.5
    # Near/far come from the points triangulated with these cameras: the fountain lies in front.
    assert 0.05 < scene.near < 1.0 < scene.far < 3.0
    half = import_cameras(fountain / "cameras.json", tmp_path / "h", "fountain", downscale=2, max_images=3)
    assert (half.frames[0].width, half.frames[0].height) == (384, 256)
    assert np.allclose(half.frames[0].K[:2], known["0000.jpg"][0][:2] / 2)


def test_add_scene_picks_cameras_json_and_reads_the_capture_kind(tmp_path):
    from factory.scenes.scene_import import add_scene
    added = add_scene(require_data("scenes", "fountain-P11"), tmp_path / "scenes", "fountain")
    assert added.kind == "cameras" and len(added.scene.frames) == 11
    assert added.scene.capture == {"kind": "inward", "view_spread_deg": pytest.approx(58.66, abs=0.01)}


@pytest.mark.parametrize("edit, problem", [
    (lambda m: "{not json", "not valid JSON"),
    (lambda m: {**m, "cameras": []}, 'no "cameras" list'),
    (lambda m: {**m, "cameras": [{k: v for k, v in c.items() if k != "C"} for c in m["cameras"]]},
     r"cameras\[0\] lacks C"),
    (lambda m: {**m, "cameras": [{**c, "K": c["K"][:2]} for c in m["cameras"]]}, r"K \(2, 3\)"),
    (lambda m: {**m, "cameras": [{**c, "R_cam_to_world": (2 * np.asarray(c["R_cam_to_world"])).tolist()}
                                 for c in m["cameras"]]}, "not a rotation"),
    (lambda m: {**m, "cameras": [{**c, "width": 1024} for c in m["cameras"]]},
     "0000.jpg is 768x512 but its camera says 1024x512"),
    (lambda m: {**m, "cameras": [{**c, "image": f"images/none{i}.jpg"} for i, c in enumerate(m["cameras"])]},
     "11 of 11 images missing .first: .*none0.jpg"),
    (lambda m: {**m, "cameras": [{**c, "image": "gt_dense_cameras/0000.jpg.camera"} for c in m["cameras"]]},
     "0000.jpg.camera: cannot read image"),
])
def test_malformed_cameras_json_is_a_one_line_error(tmp_path, edit, problem):
    fountain = require_data("scenes", "fountain-P11")
    folder = tmp_path / "capture"
    shutil.copytree(fountain / "images", folder / "images")
    shutil.copytree(fountain / "gt_dense_cameras", folder / "gt_dense_cameras")
    meta = edit(json.loads((fountain / "cameras.json").read_text()))
    (folder / "cameras.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    with pytest.raises(FactoryError, match=problem) as e:
        import_cameras(folder / "cameras.json", tmp_path / "s", "bad")
    assert "\n" not in str(e.value) and "cameras.json" in str(e.value)


def test_the_near_bound_counts_a_point_only_in_the_views_that_see_it(tmp_path):
    """castle-P19's courtyard: a few triangulated points lie next to a camera that looks away
    from them. Counted in every view, they put the near bound at 0.006 scene units and the
    NeRF's first samples at the lens, where floaters grew; counted only where a view sees them,
    near is the courtyard's nearest wall."""
    castle = require_data("scenes", "castle-P19")
    scene = import_cameras(castle / "cameras.json", tmp_path / "s", "castle", downscale=4)
    assert 0.2 < scene.near < 0.5 < 1.0 < scene.far < 3.0
