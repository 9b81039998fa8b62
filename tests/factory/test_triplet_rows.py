"""Rows of collinear views cut into several triplets (factory/triplets/rows.py, sample_row,
SceneWorker with TripletConfig.row_views): exact geometry on a procedural scene, distinct
centers, side cameras within reach, the baseline rule per cut, records the buffer accepts."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from buffer import BufferConfig, Coordinator, Reader, Writer
from common.config import ConfigError, from_dict
from factory.errors import FactoryError
from factory.scene import Scene
from factory.scenes.synth import SynthRenderer, make_scene
from factory.triplets.config import TripletConfig
from factory.triplets.gates import warp_ratio
from factory.triplets.rows import plan_cuts, within_reach
from factory.triplets.sampling import sample_row
from factory.triplets.worker import SceneWorker


@pytest.fixture(scope="module")
def forward(tmp_path_factory):
    root = tmp_path_factory.mktemp("ws") / "scenes" / "fwd"
    make_scene(root, "fwd", layout="forward", n_views=8, width=64, height=48, seed=1)
    return root, Scene.load(root), SynthRenderer.from_scene(root)


class CountingRenderer:
    """The exact renderer, counting the views it renders."""

    def __init__(self, inner):
        self.inner, self.version, self.views = inner, inner.version, 0

    def render_views(self, K, cam_from_world, height, width):
        self.views += len(cam_from_world)
        return self.inner.render_views(K, cam_from_world, height, width)


def render_one(renderer, K, pose, height, width) -> dict:
    out = renderer.render_views(torch.tensor(np.asarray(K)[None], dtype=torch.float32),
                                torch.tensor(np.asarray(pose)[None], dtype=torch.float32), height, width)
    return {key: value[0] for key, value in out.items()}


def moved(pose: np.ndarray, b: float) -> np.ndarray:
    """The camera centre moved by b along the camera's own x axis."""
    R = pose[:, :3]
    centre = -R.T @ pose[:, 3] + b * R[0]
    return np.concatenate([R, (-R @ centre)[:, None]], axis=1)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0 ** 2 / max(mse, 1e-12)))


def test_a_row_yields_triplets_of_the_exact_geometry_with_distinct_centers_within_reach(forward):
    root, scene, exact = forward
    H, W = 48, 64
    lo, hi = 1.0, 8.0
    config = TripletConfig(height=H, width=W, row_views=9, disparity_range=(lo, hi), focal_scale=(1.0, 1.0))
    renderer = CountingRenderer(exact)
    rng = np.random.default_rng(0)
    centers = np.stack([f.camera_center for f in scene.frames])
    records, rows = [], 0
    for _ in range(6):
        accepted, reasons = sample_row(renderer, scene, rng, config)
        assert reasons == []
        records += accepted
        rows += 1
    assert renderer.views <= 9 * rows
    assert len(records) >= 2.5 * rows            # several triplets per row, not one per three views
    spacings = set()
    for rec in records:
        pose, K, b = np.asarray(rec["meta"]["pose"]), np.asarray(rec["meta"]["K"]), rec["meta"]["baseline"]
        # the label is the exact geometry: d = b fx / z of the center view rendered on its own
        center = render_one(exact, K, pose, H, W)
        z = center["depth"].numpy()
        np.testing.assert_allclose(rec["disparity"], b * K[0, 0] / z, rtol=1e-4)
        assert psnr(rec["center"], (center["rgb"].clamp(0, 1) * 255).round().to(torch.uint8).numpy()) >= 35
        # the side views are the center camera moved by -b and +b along its own x axis
        for view, sign in (("left", -1.0), ("right", 1.0)):
            side = render_one(exact, K, moved(pose, sign * b), H, W)
            assert psnr(rec[view], (side["rgb"].clamp(0, 1) * 255).round().to(torch.uint8).numpy()) >= 35
        assert warp_ratio(rec) <= 1 / 3
        # every side camera within reach of the capture's cameras
        R = pose[:, :3]
        sides = -R.T @ pose[:, 3] + np.array([[-b], [b]]) * R[0]
        assert within_reach(sides, centers, config.max_reach).all()
        # the baseline rule: each cut's median disparity near the range (the target is set on the row's first view)
        assert 0.75 * lo <= float(np.median(rec["disparity"])) <= 1.25 * hi
        spacings.add(round(b, 9))
    keys = [(str(rec["meta"]["pose"]), str(rec["meta"]["K"])) for rec in records]
    assert len(set(keys)) == len(keys)           # no two triplets share a center image
    assert len(spacings) > rows                  # wider cuts (2b, 3b, ...) as well as b


def test_paper_mode_cuts_take_their_baselines_from_the_set(forward):
    root, scene, exact = forward
    config = TripletConfig(height=24, width=32, row_views=7, baseline_mode="paper", baselines=[0.02, 0.04, 0.06],
                           max_reach=0.0)
    rng = np.random.default_rng(1)
    seen = set()
    for _ in range(4):
        records, _reasons = sample_row(exact, scene, rng, config)
        for rec in records:
            assert np.isclose(rec["meta"]["baseline"], config.baselines).any()
            seen.add(round(rec["meta"]["baseline"], 9))
    assert len(seen) >= 2


def test_plan_cuts_centers_each_view_once_and_keeps_sides_within_reach():
    n = 3                                                            # views -3..3
    everything = plan_cuts(n, [True] * n, np.ones(2 * n + 1, bool), max)
    assert [k for k, _ in everything] == [-2, -1, 0, 1, 2]           # each interior view once
    assert all(1 <= m <= n - abs(k) for k, m in everything) and dict(everything)[0] == 3
    reach = np.ones(2 * n + 1, bool)
    reach[0] = False                                                 # view -3 is out of reach
    cuts = plan_cuts(n, [True] * n, reach, max)
    assert all(k - m > -3 for k, m in cuts) and dict(cuts)[0] == 2
    # only spacing 2 allowed: the sampled pose may still take its own triplet (spacing 1)
    assert plan_cuts(n, [False, True, False], np.ones(2 * n + 1, bool), min) == [(-1, 2), (0, 1), (1, 2)]
    assert plan_cuts(n, [False, False, False], np.zeros(2 * n + 1, bool), max) == [(0, 1)]


def test_row_views_must_be_odd():
    with pytest.raises(ConfigError, match="row_views"):
        from_dict(TripletConfig, {"row_views": 4}, source="test")
    with pytest.raises(ConfigError, match="row_views"):
        from_dict(TripletConfig, {"row_views": 1}, source="test")


def test_a_worker_with_rows_writes_records_the_buffer_accepts(forward, tmp_path):
    root, _scene, exact = forward
    H, W = 24, 32
    config = TripletConfig(height=H, width=W, row_views=7, disparity_range=(1.0, 4.0))
    renderer = CountingRenderer(exact)
    worker = SceneWorker(root, config, renderer=renderer, seed=0)
    coordinator = Coordinator(BufferConfig(url=str(tmp_path / "buf"), capacity=8, height=H, width=W, min_fill=1, seed=0))
    try:
        writer = Writer(coordinator.store, coordinator)
        slots = [writer.write(worker.next_triplet()) for _ in range(8)]
        assert sorted(slots) == list(range(8))
        assert renderer.views < 3 * 8                 # fewer views rendered than separate triplets need
        stats = worker.stats()
        assert stats["rendered"] == 8 and stats["rejected"] == {}
        reader = Reader(coordinator.store, coordinator, batch_size=4, prefetch=0)
        batch = reader.next_batch(timeout=30)
        assert len(batch["meta"]) == 4 and all(meta["scene"] == "fwd" for meta in batch["meta"])
        reader.close()
    finally:
        coordinator.close()


def test_a_row_whose_every_cut_fails_counts_each_and_the_worker_gives_up(forward):
    root, _scene, _exact = forward
    # no label can be this consistent: every cut of every row fails the photometric gate
    config = TripletConfig(height=24, width=32, row_views=7, disparity_range=(1.0, 4.0), max_warp_ratio=1e-9,
                           max_attempts=6)
    worker = SceneWorker(root, config, renderer="exact", seed=0)
    with pytest.raises(FactoryError, match=r"renders in a row failed the quality gate \(photometric: \d+\)"):
        worker.next_triplet()
    rejected = worker.stats()["rejected"]["photometric"]
    assert rejected >= 6 and worker.stats()["rendered"] == 0
