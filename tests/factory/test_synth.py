"""Procedural scenes: deterministic, exact depth, geometrically consistent across views."""
from __future__ import annotations

import json

import numpy as np
import pytest

from factory.errors import FactoryError
from factory.scene import Scene
from factory.scenes.synth import SynthRenderer, camera_rays, load_depth, make_scene, raycast
from nsf.cli import main


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return make_scene(tmp_path_factory.mktemp("ws") / "room", "room", n_views=4, width=64, height=48, seed=3)


def test_same_seed_same_scene_other_seed_differs(tmp_path, room):
    again = make_scene(tmp_path / "again", "room", n_views=4, width=64, height=48, seed=3)
    other = make_scene(tmp_path / "other", "room", n_views=4, width=64, height=48, seed=4)
    assert np.array_equal(again.poses, room.poses)
    for i in range(4):
        assert np.array_equal(again.load_image(i), room.load_image(i))
        assert np.array_equal(load_depth(again.root, i), load_depth(room.root, i))
    assert not np.allclose(other.poses, room.poses)
    assert not np.array_equal(other.load_image(0), room.load_image(0))


def test_scene_json_has_exact_poses_and_true_bounds(room):
    scene = Scene.load(room.root)
    assert scene.sfm is None and scene.to_source["scale"] == 1.0
    depths = np.stack([load_depth(room.root, i) for i in range(4)])
    assert scene.near < depths.min() and depths.max() < scene.far
    for f in scene.frames:
        R = f.cam_from_world[:, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
        assert np.linalg.norm(f.camera_center) < 1.0          # inside the unit sphere
        assert (room.root / f.file).is_file()


def test_renderer_reproduces_files_and_closed_scene(room):
    r = SynthRenderer.from_scene(room.root)
    out = r.render_views(room.intrinsics, room.poses, 48, 64)
    assert r.version == "exact"
    assert out["rgb"].shape == (4, 48, 64, 3) and out["depth"].shape == (4, 48, 64)
    assert bool((out["ao"] == 1).all()) and bool(out["depth"].isfinite().all())
    for i in range(4):
        assert np.array_equal(out["depth"][i].numpy(), load_depth(room.root, i))
        assert np.abs(out["rgb"][i].numpy() * 255 - room.load_image(i)).max() <= 0.5 + 1e-3


def test_depth_is_z_depth_and_lands_on_the_surface_seen_from_another_view(room):
    """Lift view 0's pixels with their depth; cast rays from view 2 towards those points: the
    hit is the point itself (visible) or closer (occluded), never behind it."""
    desc = json.loads((room.root / "synth.json").read_text())
    f0, f2 = room.frames[0], room.frames[2]
    depth = load_depth(room.root, 0).reshape(-1)
    o, d = camera_rays(f0.K, f0.cam_from_world, 48, 64)
    t0, _ = raycast(desc, o, d)                             # float64 hits along view 0's rays
    assert np.allclose(t0, depth, rtol=1e-6)
    points = o + t0[:, None] * d                            # [N,3] world
    cam0 = points @ f0.cam_from_world[:, :3].T + f0.cam_from_world[:, 3]
    assert np.allclose(cam0[:, 2], depth, rtol=1e-6)        # z-depth, not ray length
    c2 = np.broadcast_to(f2.camera_center, points.shape)
    t2, _ = raycast(desc, c2, points - c2)                  # t = 1 exactly at the lifted point
    assert (t2 <= 1 + 1e-6).all()
    assert (np.abs(t2 - 1) < 1e-6).mean() > 0.5


def test_cli_creates_refuses_and_forces(tmp_path, capsys):
    ws = str(tmp_path)
    assert main(["--workspace", ws, "synth", "fwd", "--layout", "forward", "--views", "3", "--size", "32x24"]) == 0
    scene = Scene.load(tmp_path / "scenes" / "fwd")
    assert len(scene.frames) == 3 and scene.frames[0].width == 32 and scene.frames[0].height == 24
    before = scene.load_image(0)
    assert main(["--workspace", ws, "synth", "fwd", "--views", "3", "--size", "32x24"]) == 2
    assert "--force" in capsys.readouterr().err
    assert np.array_equal(Scene.load(tmp_path / "scenes" / "fwd").load_image(0), before)
    assert main(["--workspace", ws, "synth", "fwd", "--layout", "objects", "--views", "3",
                 "--size", "32x24", "--force"]) == 0
    assert json.loads((tmp_path / "scenes" / "fwd" / "synth.json").read_text())["layout"] == "objects"


def test_bad_layout_is_a_factory_error(tmp_path):
    with pytest.raises(FactoryError, match="layout"):
        make_scene(tmp_path / "x", "x", layout="cave", n_views=3, width=16, height=12)
    assert not (tmp_path / "x").exists()
