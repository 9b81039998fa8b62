"""Triplet sampling and rendering: baseline sign/axis, disparity-targeted baselines, warp
consistency, crop/scale as intrinsics, the quality gate (factory/triplets/)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import require_data

from factory.triplets.gates import warp_error, warp_ratio
from factory.nerf import NerfConfig, fit_scene, load_nerf
from factory.scene import Scene
from factory.scenes.scene_import import add_scene
from factory.scenes.synth import SynthRenderer, make_scene
from factory.triplets.config import PoseMix, TripletConfig
from factory.triplets.gates import photometric_reject, quality_reason
from factory.triplets.poses import REACH_STEPS, camera_spacing, capped_baseline, interpolate_pose, jitter_pose, render_intrinsics, sample_pose, stereo_poses
from factory.triplets.sampling import TRAINING_VIEWPOINTS, render_stereo_views, render_triplet, sample_triplet, warp_ratio_check
from nsf.config import load, resolve_preset


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    root = tmp_path_factory.mktemp("ws") / "scenes" / "room"
    scene = make_scene(root, "room", layout="room", n_views=8, width=80, height=64, seed=3)
    return scene, SynthRenderer.from_scene(root)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0 ** 2 / max(mse, 1e-12)))


def render_rgb_u8(renderer, K, pose, height, width) -> np.ndarray:
    out = renderer.render_views(torch.tensor(K[None]), torch.tensor(pose[None]), height, width)
    return (out["rgb"][0].clamp(0, 1) * 255).round().to(torch.uint8).numpy()


def moved_along_own_x(pose: np.ndarray, b: float) -> np.ndarray:
    """The camera centre moved by b along the camera's x axis (row 0 of R, in world)."""
    R = pose[:, :3]
    centre = -R.T @ pose[:, 3] + b * R[0]
    return np.concatenate([R, (-R @ centre)[:, None]], axis=1)


def test_right_view_is_the_camera_moved_plus_b_along_its_own_x(room):
    scene, renderer = room
    rng = np.random.default_rng(0)
    pose = jitter_pose(scene.frames[2].cam_from_world, rng, 10.0, 0.05)   # R not world-aligned
    K = scene.frames[2].K
    b = 0.12
    rec = render_triplet(renderer, K, pose, b, 64, 80, scene="room")
    right = render_rgb_u8(renderer, K, moved_along_own_x(pose, b), 64, 80)
    left = render_rgb_u8(renderer, K, moved_along_own_x(pose, -b), 64, 80)
    assert psnr(rec["right"], right) >= 25
    assert psnr(rec["left"], left) >= 25
    assert psnr(rec["right"], left) < 25          # the sign matters: a mirrored baseline differs
    assert rec["meta"]["baseline"] == b and rec["meta"]["nerf_version"] == "exact"
    assert np.allclose(rec["meta"]["pose"], pose)


def test_stereo_views_are_left_center_right_from_left_to_right(room):
    scene, renderer = room
    pose = jitter_pose(scene.frames[1].cam_from_world, np.random.default_rng(1), 10.0, 0.05)
    b = 0.1
    centres = [-p[:, :3].T @ p[:, 3] for p in stereo_poses(pose, b)]   # camera centres, world
    x_axis = pose[0, :3]                                                 # the center camera's x, in world
    along = [float(c @ x_axis) for c in centres]
    np.testing.assert_allclose(np.diff(along), [b, b], atol=1e-12)       # left < center < right, b apart
    np.testing.assert_allclose(centres[1], -pose[:, :3].T @ pose[:, 3], atol=1e-12)
    K = scene.frames[1].K
    full = render_stereo_views(renderer, K, pose, b, 32, 40)
    center = renderer.render_views(torch.tensor(K[None], dtype=torch.float32),
                                   torch.tensor(pose[None], dtype=torch.float32), 32, 40)
    for key in ("rgb", "depth", "ao"):                                   # the center is the middle view
        torch.testing.assert_close(full[key][1], center[key][0])
    rec = render_triplet(renderer, K, pose, b, 32, 40)
    assert psnr(rec["center"], render_rgb_u8(renderer, K, pose, 32, 40)) >= 40
    assert psnr(rec["left"], rec["center"]) < 40 and psnr(rec["right"], rec["center"]) < 40


@pytest.mark.parametrize("mode", ["disparity", "paper"])
def test_warping_with_the_rendered_disparity_explains_left_and_right(room, mode):
    scene, renderer = room
    config = TripletConfig(height=48, width=64, baseline_mode=mode, baselines=[0.05, 0.1],
                           disparity_range=(3.0, 8.0), focal_scale=(1.0, 1.5))
    rng = np.random.default_rng(1)
    for _ in range(4):
        rec, reason = sample_triplet(renderer, scene, rng, config)
        assert reason is None
        assert warp_ratio(rec) <= 1 / 3
        d = rec["disparity"].astype(np.float64)
        mask = rec["ao"].astype(np.float32) >= 0.5
        zero = np.zeros_like(d)
        # Each side on its own: right at x - d, left at x + d; the wrong sign is no better than no warp.
        for view, sign in (("right", -1.0), ("left", 1.0)):
            explained = warp_error(rec["center"], rec[view], sign * d, mask)
            assert explained <= warp_error(rec["center"], rec[view], zero, mask) / 3
            assert warp_error(rec["center"], rec[view], -sign * d, mask) > 3 * explained


def test_the_warp_ratio_judges_each_pixel_by_the_side_view_that_sees_it():
    """A textured plane at 4 px disparity; one side view has a block the center cannot see in
    it (an occluder). Per pixel the better side view explains the center, so the occluded
    block costs nothing; garbage in both side views at the same pixels does."""
    rng = np.random.default_rng(0)
    H, W, d = 32, 64, 4
    texture = rng.integers(0, 256, (H, W + 2 * d, 3)).astype(np.uint8)     # [H,W+2d,3]
    center = texture[:, d:d + W]
    right, left = texture[:, 2 * d:], texture[:, :W]        # right(x - d) = center(x) = left(x + d)
    record = {"center": center, "right": right.copy(), "left": left.copy(),
              "disparity": np.full((H, W), d, np.float32), "ao": np.ones((H, W), np.float32)}
    assert warp_ratio(record) < 0.01
    block = (slice(8, 24), slice(20, 40))                    # in center columns 24-43 for right, 16-35 for left
    record["right"][block] = 255 - record["right"][block]
    assert warp_ratio(record) < 0.01                         # the left view sees those pixels
    mask = np.ones((H, W), bool)
    assert warp_error(center, record["right"], np.full((H, W), -d), mask) > 10     # the right view alone fails
    record["left"][block] = 255 - record["left"][block]      # now columns 24-35 are seen by neither
    assert warp_ratio(record) > 0.05
    assert np.isnan(warp_ratio(dict(record, ao=np.zeros((H, W), np.float32))))   # no confident pixel


@pytest.mark.slow
def test_disparity_targeted_medians_cover_the_range(room):
    scene, renderer = room
    d_min, d_max = 1.0, 8.0
    config = TripletConfig(height=32, width=40, disparity_range=(d_min, d_max), focal_scale=(1.0, 2.0),
                           poses=PoseMix(train=1, jitter=1, interpolate=1))
    rng = np.random.default_rng(2)
    medians = []
    for _ in range(200):
        rec, reason = sample_triplet(renderer, scene, rng, config)
        assert reason is None
        medians.append(np.median(rec["disparity"][rec["ao"] >= 0.5]))
    medians = np.array(medians)
    assert medians.min() >= d_min - 0.1 and medians.max() <= d_max + 0.1
    counts, _ = np.histogram(np.clip(medians, d_min, d_max), bins=10, range=(d_min, d_max))
    assert (counts > 0).all(), counts


def test_paper_baselines_come_from_the_set(room):
    scene, renderer = room
    config = TripletConfig(height=16, width=20, baseline_mode="paper", baselines=[0.1, 0.05])
    rng = np.random.default_rng(3)
    seen = {sample_triplet(renderer, scene, rng, config)[0]["meta"]["baseline"] for _ in range(12)}
    assert seen == {0.1, 0.05}


def test_a_crop_and_scale_equal_the_window_of_a_full_frame_render(room):
    scene, renderer = room
    frame = scene.frames[1]
    config = TripletConfig(height=24, width=40, focal_scale=(1.2, 1.6), random_crop=True)
    rng = np.random.default_rng(4)
    for _ in range(2):
        K = render_intrinsics(frame.K, frame.width, frame.height, rng, config)
        s = K[0, 0] / frame.K[0, 0]
        x0, y0 = s * frame.K[0, 2] - K[0, 2], s * frame.K[1, 2] - K[1, 2]
        assert abs(x0 - round(x0)) < 1e-9 and abs(y0 - round(y0)) < 1e-9 and (x0, y0) != (0, 0)
        x0, y0 = round(x0), round(y0)
        K_full = frame.K.copy()
        K_full[:2] *= s
        Hf, Wf = int(s * frame.height), int(s * frame.width)
        assert x0 + 40 <= Wf and y0 + 24 <= Hf
        crop = render_triplet(renderer, K, frame.cam_from_world, 0.1, 24, 40)
        full = render_triplet(renderer, K_full, frame.cam_from_world, 0.1, Hf, Wf)
        window = (slice(y0, y0 + 24), slice(x0, x0 + 40))
        for key in ("left", "center", "right"):
            diff = np.abs(crop[key].astype(int) - full[key][window].astype(int))
            assert diff.max() <= 1 and (diff > 0).mean() < 0.01, key
        np.testing.assert_allclose(crop["disparity"], full["disparity"][window], rtol=1e-4)
        np.testing.assert_array_equal(crop["ao"], full["ao"][window])


def test_sampled_focal_and_crop_respect_the_config(room):
    scene, _ = room
    frame = scene.frames[0]                                     # 80x64
    config = TripletConfig(height=32, width=48, focal_scale=(1.0, 1.5))
    rng = np.random.default_rng(5)
    s_min = max(48 / 80, 32 / 64)
    for _ in range(50):
        K = render_intrinsics(frame.K, frame.width, frame.height, rng, config)
        s = K[0, 0] / frame.K[0, 0]
        assert s_min - 1e-9 <= s <= 1.5 * s_min + 1e-9
        x0, y0 = s * frame.K[0, 2] - K[0, 2], s * frame.K[1, 2] - K[1, 2]
        assert 0 <= x0 <= s * 80 - 48 + 1e-9 and 0 <= y0 <= s * 64 - 32 + 1e-9
    fixed = dataclasses.replace(config, focal_scale=(1.0, 1.0), random_crop=False, height=64, width=80)
    np.testing.assert_allclose(render_intrinsics(frame.K, 80, 64, rng, fixed), frame.K)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def test_jittered_and_interpolated_poses(room):
    scene, _ = room
    a, b = scene.frames[0].cam_from_world, scene.frames[1].cam_from_world
    centre = lambda p: -p[:, :3].T @ p[:, 3]                     # noqa: E731
    np.testing.assert_allclose(interpolate_pose(a, b, 0.0), a, atol=1e-9)
    np.testing.assert_allclose(interpolate_pose(a, b, 1.0), b, atol=1e-9)
    mid = interpolate_pose(a, b, 0.5)
    assert abs(_angle_deg(mid[:, :3], a[:, :3]) - _angle_deg(mid[:, :3], b[:, :3])) < 1e-6
    assert _angle_deg(a[:, :3], b[:, :3]) > 1.0
    np.testing.assert_allclose(centre(mid), (centre(a) + centre(b)) / 2, atol=1e-9)
    rng = np.random.default_rng(6)
    angles, moves = [], []
    for _ in range(100):
        j = jitter_pose(a, rng, 4.0, 0.05)
        np.testing.assert_allclose(j[:, :3] @ j[:, :3].T, np.eye(3), atol=1e-9)
        angles.append(_angle_deg(j[:, :3], a[:, :3]))
        moves.append(np.linalg.norm(centre(j) - centre(a)))
    assert max(angles) <= 4.0 + 1e-6 and max(angles) > 2.0
    assert max(moves) <= 0.05 + 1e-9 and max(moves) > 0.025
    train_only = TripletConfig(poses=PoseMix(train=1, jitter=0, interpolate=0))
    poses = scene.poses
    for _ in range(10):
        _, pose = sample_pose(scene, rng, train_only)
        assert np.abs(poses - pose).max(axis=(1, 2)).min() == 0


def test_quality_gate_rejects_low_ao_and_non_finite_renders(room):
    scene, renderer = room
    frame = scene.frames[0]
    config = TripletConfig(ao_threshold=0.5, min_ao_fraction=0.6)
    views = render_stereo_views(renderer, frame.K, frame.cam_from_world, 0.1, 16, 20)
    assert quality_reason(views, config) is None
    low = dict(views, ao=views["ao"].clone())
    low["ao"][0, :7] = 0.3                      # the left view's AO does not gate
    low["ao"][2, :7] = 0.3                      # nor the right's
    assert quality_reason(low, config) is None
    low["ao"][1, :7] = 0.3                      # 7 of 16 rows of the center below the threshold
    assert quality_reason(low, config) == "low_ao"
    assert quality_reason({key: low[key][1:2] for key in low}, config) == "low_ao"  # the center alone
    low["ao"][1, :7] = 0.5                      # exactly at the threshold counts as covered
    assert quality_reason(low, config) is None
    for key in ("rgb", "depth", "ao"):
        bad = dict(views, **{key: views[key].clone()})
        bad[key][2].view(-1)[5] = float("nan") if key != "depth" else float("inf")
        assert quality_reason(bad, config) == "non_finite", key


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="disparity_range"):
        TripletConfig(disparity_range=(5.0, 1.0))
    with pytest.raises(ValueError, match="focal_scale"):
        TripletConfig(focal_scale=(0.5, 1.0))
    with pytest.raises(ValueError, match="poses"):
        TripletConfig(poses=PoseMix(0, 0, 0))


# -- with a fitted NeRF ---------------------------------------------------------------------------

def nerf_stereo_psnrs(fitted_room, b=0.05):
    """PSNR of the NeRF's right/left views vs exact renders from the camera moved +b / -b."""
    scene, _ = fitted_room
    nerf, exact = load_nerf(scene.root), SynthRenderer.from_scene(scene.root)
    rows = []
    for i in (1, 4):                                   # training viewpoints (held-out: every 8th)
        K, pose = scene.frames[i].K, scene.frames[i].cam_from_world
        rec = render_triplet(nerf, K, pose, b, 48, 64, scene="nroom")
        plus = render_rgb_u8(exact, K, moved_along_own_x(pose, b), 48, 64)
        minus = render_rgb_u8(exact, K, moved_along_own_x(pose, -b), 48, 64)
        rows.append((psnr(rec["right"], plus), psnr(rec["right"], minus), psnr(rec["left"], minus)))
    return rows


@pytest.mark.slow
def test_nerf_right_view_is_the_camera_moved_plus_b_along_its_own_x(fitted_room):
    for right_plus, right_minus, left_minus in nerf_stereo_psnrs(fitted_room):
        assert right_plus >= 25 and left_minus >= 25                   # measured: 27.2-27.5 and 25.7-27.4 dB
        assert right_plus > right_minus + 3                            # the sign and axis of the baseline


@pytest.mark.slow
def test_scene_worker_renders_with_the_fitted_nerf(fitted_room):
    from factory.triplets.worker import SceneWorker
    scene, _ = fitted_room
    nerf = load_nerf(scene.root)
    config = TripletConfig(height=24, width=32, disparity_range=(1.0, 4.0))
    worker = SceneWorker(scene.root, config, renderer="nerf", seed=0)
    assert worker.nerf_version == nerf.version and worker.nerf_version != "exact"
    rec = worker.next_triplet()
    assert rec["meta"]["nerf_version"] == nerf.version and rec["center"].shape == (24, 32, 3)
    assert worker.stats()["rendered"] == 1


# of the cpu preset's 1500: enough for the ratio (fern <= 0.26, fountain-P11 <= 0.14 at training
# viewpoints; benchmarks/README.md), about 2 minutes each on one core
REAL_STEPS = 400



def test_the_photometric_gate_rejects_a_label_its_views_do_not_explain(room):
    scene, renderer = room
    assert TripletConfig().max_warp_ratio == 0.0                          # off unless asked for
    config = TripletConfig(height=48, width=64, disparity_range=(3.0, 8.0), max_warp_ratio=0.8)
    rng = np.random.default_rng(2)
    rec, reason = sample_triplet(renderer, scene, rng, config)
    assert reason is None and not photometric_reject(rec, config)
    wrong = dict(rec, disparity=np.zeros_like(rec["disparity"]) + 2.0 * rec["disparity"].max())
    assert photometric_reject(wrong, config)                              # a disparity the views deny
    assert not photometric_reject(wrong, dataclasses.replace(config, max_warp_ratio=0.0))   # 0: no check

    # a renderer whose depth is wrong by half: every triplet fails the gate, counted as photometric
    class HalfDepth:
        version = renderer.version

        def render_views(self, *args, **kwargs):
            views = renderer.render_views(*args, **kwargs)
            return dict(views, depth=views["depth"] * 0.5)

    results = [sample_triplet(HalfDepth(), scene, rng, config) for _ in range(3)]
    assert all(record is None and why == "photometric" for record, why in results)


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("capture", ["fern", "fountain-P11"])
def test_real_triplets_are_explained_by_their_disparity(tmp_path, capture):
    """The real-scene check: the cpu preset fitted on a real capture as `nsf scene add` adds it
    (fern: LLFF, forward-facing, NDC; fountain-P11: a Strecha scene from its ground-truth
    cameras, contracted space), triplets at its training viewpoints and at the default mix of
    sampled poses; per pixel the better of right warped by -d and left by +d leaves at most 0.3
    of the better unwarped error (factory.triplets.gates.warp_ratio), over AO >= 0.5 pixels."""
    root = add_scene(require_data("scenes", capture), tmp_path / "scenes", capture).root
    config = load(NerfConfig, resolve_preset("cpu", "nerf"), [f"fit.steps={REAL_STEPS}"])   # space: auto
    fit_scene(root, config, progress=False)
    renderer, scene = load_nerf(root), Scene.load(root)
    for poses in (TRAINING_VIEWPOINTS, PoseMix()):
        ratios = warp_ratio_check(renderer, scene, count=3, poses=poses)
        assert len(ratios) == 3
        assert max(ratios) <= 0.3, (poses, ratios)


def test_the_baseline_is_capped_where_a_side_camera_would_leave_the_capture():
    # five cameras on a line along x, 0.1 apart, all looking along +z: reach 2 = 0.2 scene units
    centers = np.stack([[0.1 * i, 0.0, 0.0] for i in range(5)])
    assert camera_spacing(centers) == pytest.approx(0.1)
    at = lambda x: np.concatenate([np.eye(3), [[-x], [0.0], [0.0]]], axis=1)    # cam_from_world [3,4]
    # in the middle: either side camera within 0.2 of a camera for any b up to 0.4
    assert capped_baseline(0.35, at(0.2), centers, 2.0) == pytest.approx(0.35)
    # at the end camera: the right camera may go 0.2 beyond it, no further
    b = capped_baseline(0.5, at(0.4), centers, 2.0)
    assert 0.2 - 0.5 / REACH_STEPS < b <= 0.2
    assert capped_baseline(0.5, at(0.4), centers, 4.0) == pytest.approx(0.4, abs=0.5 / REACH_STEPS)
    # a center far outside the capture: nothing fits, the smallest candidate is kept
    assert capped_baseline(0.5, at(3.0), centers, 2.0) == pytest.approx(0.5 / REACH_STEPS)


def test_spread_scale_lowers_the_confidence_of_labels_spread_over_the_ray(room):
    """triplets.spread_scale > 0: a record's confidence is AO * exp(-(b fx s / spread_scale)^2)
    for an inverse-depth spread s; 0 keeps AO (the exact renderer's spread is 0)."""
    scene, renderer = room

    class Spread:
        """The exact renderer with a known spread on the right half of every view."""
        version = renderer.version

        def render_views(self, *args, **kwargs):
            views = renderer.render_views(*args, **kwargs)
            std = torch.zeros_like(views["depth"])
            std[..., std.shape[-1] // 2:] = 0.3                           # 1 / scene units
            return dict(views, inverse_depth_std=std)

    config = TripletConfig(height=48, width=64, disparity_range=(3.0, 8.0), spread_scale=1.5)
    exact, _ = sample_triplet(renderer, scene, np.random.default_rng(4), config)
    assert np.all(exact["ao"] == 1)
    for spread_scale in (0.0, 1.5):
        rec, reason = sample_triplet(Spread(), scene, np.random.default_rng(4), dataclasses.replace(config, spread_scale=spread_scale))
        assert reason is None
        confidence = rec["ao"].astype(np.float64)
        assert np.all(confidence[:, :32] == 1)
        spread_px = rec["meta"]["baseline"] * rec["meta"]["K"][0][0] * 0.3
        expected = np.exp(-(spread_px / spread_scale) ** 2) if spread_scale else 1.0
        np.testing.assert_allclose(confidence[:, 32:], expected, atol=1e-3)   # float16
        if spread_scale:
            assert 0.05 < expected < 0.95                                  # the test sees the factor
