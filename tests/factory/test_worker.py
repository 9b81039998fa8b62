"""SceneWorker: record schema, exactness at training viewpoints, determinism, rejection
counting (factory/triplets/worker.py)."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest

from factory.errors import FactoryError
from factory.scenes.synth import SynthRenderer, load_depth, make_scene
from factory.triplets.config import PoseMix, TripletConfig
from factory.triplets.worker import SceneWorker


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("ws") / "scenes" / "fwd"
    make_scene(root, "fwd", layout="forward", n_views=5, width=40, height=32, seed=1)
    return root


class FaultyRenderer:
    """The real exact renderer whose outputs are damaged on chosen calls (a NeRF that
    diverged to NaN, looks at empty space, or is not fitted yet and renders one grey colour):
    call index -> "nan" | "empty" | "flat"."""

    def __init__(self, root, faults: dict[int, str]):
        self.inner = SynthRenderer.from_scene(root)
        self.version = "faulty"
        self.faults = faults
        self.calls = 0

    def render_views(self, K, cam_from_world, height, width):
        out = self.inner.render_views(K, cam_from_world, height, width)
        fault = self.faults.get(self.calls) or self.faults.get("always")
        self.calls += 1
        if fault == "nan":
            out["depth"][0, 0, 0] = float("nan")
        elif fault == "empty":
            out["ao"][:] = 0.0
        elif fault == "flat":
            out["rgb"][:] = 0.5
        return out


def test_records_follow_the_triplet_schema(scene_root):
    config = TripletConfig(height=24, width=32, disparity_range=(2.0, 6.0))
    worker = SceneWorker(scene_root, config, renderer="exact", seed=0)
    assert worker.scene_name == "fwd" and worker.nerf_version == "exact"
    for _ in range(3):
        rec = worker.next_triplet()
        for key in ("left", "center", "right"):
            assert rec[key].shape == (24, 32, 3) and rec[key].dtype == np.uint8
        assert rec["disparity"].shape == (24, 32) and rec["disparity"].dtype == np.float32
        assert rec["ao"].shape == (24, 32) and rec["ao"].dtype == np.float16
        assert (rec["disparity"] > 0).all() and 2.0 <= np.median(rec["disparity"]) <= 6.0
        meta = rec["meta"]
        assert set(meta) == {"scene", "baseline", "K", "pose", "nerf_version", "render_seconds"}
        assert meta["scene"] == "fwd" and meta["nerf_version"] == "exact" and meta["render_seconds"] > 0
        assert np.asarray(meta["K"]).shape == (3, 3) and np.asarray(meta["pose"]).shape == (3, 4)
        assert msgpack.unpackb(msgpack.packb(meta)) == meta
    stats = worker.stats()
    assert stats["rendered"] == 3 and stats["rejected"] == {} and stats["seconds_per_triplet"] > 0
    assert stats["scene"] == "fwd" and stats["nerf_version"] == "exact"


def test_training_viewpoints_give_the_exact_disparity(scene_root):
    """Poses = training views, no scale or crop: K and depth are the frame's, d = b fx / z."""
    config = TripletConfig(height=32, width=40, poses=PoseMix(train=1, jitter=0, interpolate=0),
                           focal_scale=(1.0, 1.0), random_crop=False, baseline_mode="paper", baselines=[0.1])
    worker = SceneWorker(scene_root, config, renderer="exact", seed=1)
    for _ in range(3):
        rec = worker.next_triplet()
        pose = np.asarray(rec["meta"]["pose"])
        i = int(np.argmin(np.abs(worker.scene.poses - pose).max(axis=(1, 2))))
        np.testing.assert_array_equal(pose, worker.scene.frames[i].cam_from_world)
        np.testing.assert_allclose(rec["meta"]["K"], worker.scene.frames[i].K)
        fx = worker.scene.frames[i].K[0, 0]
        np.testing.assert_allclose(rec["disparity"], 0.1 * fx / load_depth(scene_root, i), rtol=1e-5)
        stored = worker.scene.load_image(i)
        assert np.abs(rec["center"].astype(int) - stored.astype(int)).max() <= 1


def test_same_seed_same_triplets(scene_root):
    config = TripletConfig(height=16, width=20, disparity_range=(1.0, 4.0))
    a = [SceneWorker(scene_root, config, renderer="exact", seed=7).next_triplet() for _ in range(2)]
    b = SceneWorker(scene_root, config, renderer="exact", seed=7).next_triplet()
    c = SceneWorker(scene_root, config, renderer="exact", seed=8).next_triplet()
    np.testing.assert_array_equal(a[0]["center"], a[1]["center"])
    np.testing.assert_array_equal(a[0]["disparity"], b["disparity"])
    assert a[0]["meta"]["pose"] == b["meta"]["pose"] and a[0]["meta"]["baseline"] == b["meta"]["baseline"]
    assert c["meta"]["baseline"] != b["meta"]["baseline"]


def test_rejected_renders_are_retried_and_counted(scene_root):
    # Paper mode: one render_views call per attempt, so calls 0 and 2 fail, 1, 3 and 4 pass.
    config = TripletConfig(height=16, width=20, baseline_mode="paper", baselines=[0.05])
    renderer = FaultyRenderer(scene_root, {0: "nan", 2: "empty"})
    worker = SceneWorker(scene_root, config, renderer=renderer, seed=0)
    for _ in range(3):
        rec = worker.next_triplet()
        assert np.isfinite(rec["disparity"]).all() and (rec["ao"] == 1).all()
    assert renderer.calls == 5
    stats = worker.stats()
    assert stats["rendered"] == 3 and stats["rejected"] == {"non_finite": 1, "low_ao": 1}
    assert stats["nerf_version"] == "faulty"


def test_disparity_mode_gates_the_center_before_rendering_the_sides(scene_root):
    config = TripletConfig(height=16, width=20, disparity_range=(1.0, 3.0))
    renderer = FaultyRenderer(scene_root, {0: "empty"})
    worker = SceneWorker(scene_root, config, renderer=renderer, seed=0)
    worker.next_triplet()
    assert renderer.calls == 3            # rejected center, then center + (left, right)
    assert worker.stats()["rejected"] == {"low_ao": 1}


def test_a_renderer_that_always_fails_the_gate_is_an_error(scene_root):
    config = TripletConfig(height=16, width=20, max_attempts=4)
    worker = SceneWorker(scene_root, config, renderer=FaultyRenderer(scene_root, {"always": "empty"}))
    with pytest.raises(FactoryError, match=r"4 renders in a row failed the quality gate \(low_ao: 4\)"):
        worker.next_triplet()
    assert worker.stats()["rejected"] == {"low_ao": 4} and worker.stats()["rendered"] == 0
    # a NeRF that renders one colour everywhere stops its worker too (the buffer refuses such views)
    config = TripletConfig(height=16, width=20, max_attempts=4, baseline_mode="paper", baselines=[0.05])
    worker = SceneWorker(scene_root, config, renderer=FaultyRenderer(scene_root, {"always": "flat"}))
    with pytest.raises(FactoryError, match=r"4 renders in a row failed the quality gate \(flat_image: 4\)"):
        worker.next_triplet()


def test_unknown_renderer_and_missing_scene_are_clear_errors(scene_root, tmp_path):
    with pytest.raises(FactoryError, match="renderer 'magic': unknown"):
        SceneWorker(scene_root, TripletConfig(), renderer="magic")
    with pytest.raises(FactoryError, match="not a scene"):
        SceneWorker(tmp_path / "nothing", TripletConfig(), renderer="exact")
