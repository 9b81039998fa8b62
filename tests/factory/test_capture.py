"""SfM on real and procedural captures, image-folder reading, video frame selection, alignment."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from conftest import require_data

from factory.scenes.align import camera_extent, from_camera_to_world, pose_errors, rotation_angle_deg
from factory.scenes.capture import pose_image_folder, pose_video
from factory.errors import FactoryError
from factory.scenes.images import copy_images, scan_folder
from factory.scene import Scene
from factory.scenes.video import choose_frames, extract_frames, sharpness


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _poses_by_name(scene: Scene) -> dict[str, np.ndarray]:
    return {f.source_name: f.cam_from_world for f in scene.frames}


def test_umeyama_recovers_a_similarity_and_pose_errors_vanish():
    rng = np.random.default_rng(1)
    R_world, s, t = _random_rotation(rng), 3.7, np.array([1.0, -2.0, 0.5])
    poses = []
    for _ in range(6):
        R = _random_rotation(rng)
        poses.append(np.concatenate([R, rng.normal(size=(3, 1))], axis=1))
    poses = np.stack(poses)
    # The same cameras in a world scaled/rotated/shifted: x' = s R_world x + t.
    R_new = poses[:, :, :3] @ R_world.T
    t_new = s * poses[:, :, 3] - np.einsum("nij,j->ni", R_new, t)
    moved = np.concatenate([R_new, t_new[:, :, None]], axis=2)
    centre, rot, sim = pose_errors(poses, moved)
    assert sim.scale == pytest.approx(s)
    assert rotation_angle_deg(sim.rotation.T @ R_world) < 1e-6
    assert centre.max() < 1e-9 and rot.max() < 1e-5
    # Turning one camera by 1 degree about its centre shows up as 1 degree for that camera only.
    tilt = cv2.Rodrigues(np.array([np.radians(1.0), 0.0, 0.0]))[0]
    moved[2] = tilt @ moved[2]
    _, rot, _ = pose_errors(poses, moved)
    assert rot[2] == pytest.approx(1.0, abs=0.05) and np.delete(rot, 2).max() < 0.05


def _fountain_gt(folder) -> dict[str, np.ndarray]:
    cams = json.loads((folder / "cameras.json").read_text())["cameras"]
    poses = from_camera_to_world(np.array([c["R_cam_to_world"] for c in cams]), np.array([c["C"] for c in cams]))
    return {c["image"].split("/")[-1]: pose for c, pose in zip(cams, poses)}


@pytest.mark.slow
def test_fountain_sfm_matches_ground_truth_cameras(tmp_path):
    folder = require_data("scenes", "fountain-P11")
    scene, warnings = pose_image_folder(folder / "images", tmp_path / "scene", "fountain", tmp_path / "work")
    assert warnings == []
    assert scene.sfm["registered"] == scene.sfm["total"] == 11 == len(scene.frames)
    assert 0 < scene.sfm["reprojection_error_px"] < 1.0
    gt = _fountain_gt(folder)
    est = _poses_by_name(scene)
    names = sorted(est)
    ref = np.stack([gt[n] for n in names])
    centre, rot, _ = pose_errors(np.stack([est[n] for n in names]), ref)
    assert np.median(centre) < 0.01 * camera_extent(ref)
    assert np.median(rot) < 0.5
    # Undistorted to PINHOLE: K has no skew, image files match the frames' sizes.
    f0 = scene.frames[0]
    assert scene.load_image(0).shape == (f0.height, f0.width, 3)
    assert f0.K[0, 1] == 0 and abs(f0.K[0, 0] - 689.9) < 10
    assert 0 < scene.near < scene.far
    assert Scene.load(tmp_path / "scene").sfm == scene.sfm


@pytest.mark.slow
def test_procedural_scene_sfm_recovers_exact_poses(tmp_path):
    from factory.scenes.synth import make_scene
    exact = make_scene(tmp_path / "synth", "synth", layout="room", n_views=12, width=320, height=240, seed=0)
    scene, _ = pose_image_folder(exact.root / "images", tmp_path / "sfm", "sfm", tmp_path / "work")
    assert scene.sfm["registered"] == 12
    truth = _poses_by_name(exact)
    names = sorted(truth)
    _, rot, _ = pose_errors(np.stack([_poses_by_name(scene)[n] for n in names]), np.stack([truth[n] for n in names]))
    assert np.median(rot) < 0.2


def test_scan_folder_skips_corrupt_and_non_images_and_thins_evenly(tmp_path):
    rng = np.random.default_rng(0)
    for i in range(7):
        cv2.imwrite(str(tmp_path / f"{i:02d}.jpg"), rng.integers(0, 255, (40, 60, 3), dtype=np.uint8))
    good = (tmp_path / "03.jpg").read_bytes()
    (tmp_path / "03.jpg").write_bytes(good[: len(good) // 2])             # truncated JPEG
    (tmp_path / "09.png").write_bytes(b"not a png at all")
    (tmp_path / "notes.txt").write_text("hello")
    found = scan_folder(tmp_path)
    assert [p.name for p in found.paths] == ["00.jpg", "01.jpg", "02.jpg", "04.jpg", "05.jpg", "06.jpg"]
    assert sorted(found.corrupt) == ["03.jpg", "09.png"] and found.not_images == ["notes.txt"]
    assert len(found.warnings()) == 2 and "2 corrupt" in found.warnings()[1]
    thinned = scan_folder(tmp_path, max_images=3)
    assert [p.name for p in thinned.paths] == ["00.jpg", "02.jpg", "06.jpg"]
    names = copy_images(thinned.paths, tmp_path / "out", downscale=4)
    assert cv2.imread(str(tmp_path / "out" / names[0])).shape == (10, 15, 3)
    with pytest.raises(FactoryError, match="at least 3"):
        scan_folder(tmp_path, max_images=2)


def _with_exif_orientation(jpeg: bytes, orientation: int) -> bytes:
    """The JPEG with an EXIF APP1 segment holding only the Orientation tag (0x0112)."""
    tiff = b"II*\x00" + (8).to_bytes(4, "little") + (1).to_bytes(2, "little")
    tiff += (0x0112).to_bytes(2, "little") + (3).to_bytes(2, "little") + (1).to_bytes(4, "little")
    tiff += orientation.to_bytes(2, "little") + b"\x00\x00" + (0).to_bytes(4, "little")
    app1 = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpeg[2:]


def test_exif_rotated_photos_are_stored_upright_and_plain_ones_copied(tmp_path):
    rng = np.random.default_rng(0)
    _, jpeg = cv2.imencode(".jpg", rng.integers(0, 255, (40, 60, 3), dtype=np.uint8))
    (tmp_path / "plain.jpg").write_bytes(jpeg.tobytes())
    (tmp_path / "phone.jpg").write_bytes(_with_exif_orientation(jpeg.tobytes(), 6))   # 90 degrees clockwise
    copy_images([tmp_path / "plain.jpg", tmp_path / "phone.jpg"], tmp_path / "out")
    assert (tmp_path / "out" / "plain.jpg").read_bytes() == jpeg.tobytes()
    raw = cv2.imread(str(tmp_path / "out" / "phone.jpg"), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    assert raw.shape == (60, 40, 3)                    # the pixels themselves are upright now


def _blur(img: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(img, (0, 0), 4.0)


def test_video_frames_are_evenly_spread_and_sharp(tmp_path):
    folder = require_data("scenes", "fox", "images")
    frames = [cv2.imread(str(p)) for p in sorted(folder.glob("*.jpg"))[:24]]
    blurred = {i for i in range(24) if i % 3 != 1}                        # 2 of every 3 frames blurred
    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (270, 480))
    for i, f in enumerate(frames):
        writer.write(_blur(f) if i in blurred else f)
    writer.release()
    names = extract_frames(video, tmp_path / "frames", max_images=8)
    indices = [int(n.split("_")[1].split(".")[0]) for n in names]
    assert len(indices) == 8 and not set(indices) & blurred
    assert np.all(np.diff(indices) == 3)                                  # one per segment of 3
    assert sharpness(frames[1]) > 3 * sharpness(_blur(frames[1]))
    # A segment made only of blur is dropped rather than kept.
    assert choose_frames(np.array([10.0, 11, 1, 1, 12, 10]), 3) == [1, 4]


@pytest.mark.slow
def test_video_capture_is_posed(tmp_path):
    folder = require_data("scenes", "fox", "images")
    video = tmp_path / "fox.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (270, 480))
    for p in sorted(folder.glob("*.jpg"))[:36]:
        writer.write(cv2.imread(str(p)))
    writer.release()
    scene, _ = pose_video(video, tmp_path / "scene", "fox", tmp_path / "work", max_images=10)
    assert scene.sfm["total"] == 10 and scene.sfm["registered"] >= 9
    assert all(f.source_name.startswith("frame_") for f in scene.frames)
    shutil.rmtree(tmp_path / "work")
    assert len(list((tmp_path / "scene" / "images").iterdir())) == len(scene.frames)


def test_sizes_a_few_pixels_apart_get_a_camera_each(tmp_path):
    """768x512 and 765x510 JPEGs decode alike at 1/8 size; SfM must still see two sizes (one camera
    each), or the images of the other size fail to register with the first one's camera."""
    from factory.scenes.capture import _same_size
    rng = np.random.default_rng(0)
    for name, (w, h) in {"a.jpg": (768, 512), "b.jpg": (765, 510), "c.jpg": (768, 512)}.items():
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 255, (h, w), dtype=np.uint8))
    assert _same_size(tmp_path, ["a.jpg", "c.jpg"]) and not _same_size(tmp_path, ["a.jpg", "b.jpg", "c.jpg"])
