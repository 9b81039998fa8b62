"""The NS loss: warp convention, photometric distance, batch independence, the sign and shift of
the true disparity on exact procedural triplets, out-of-view pixels, AO filtering, the
sequence weights, every ablation row, the SGM proxy labels and the warp confidence of labels."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from learner.config import LOSS_ROWS, LossConfig, TrainConfig
from learner.losses import (ns_loss, photometric_distance, sequence_weights, warp, warp_confidence, window_mean,
                            window_stats)

H, W = 64, 128


def render_triplets(root, n: int = 2, height: int = H, width: int = W, baseline: float = 0.08) -> list[dict]:
    """n exact triplet records of a procedural room scene (factory.scenes.synth ray caster)."""
    from factory.scenes.synth import SynthRenderer, make_scene
    from factory.triplets.sampling import render_triplet
    scene = make_scene(root, "loss-test", width=width, height=height, n_views=max(3, n), seed=3)
    renderer = SynthRenderer.from_scene(root)
    return [render_triplet(renderer, f.K, f.cam_from_world, baseline, height, width)
            for f in scene.frames[:n]]


def stack(records: list[dict]) -> dict:
    """Records -> a buffer-style batch (uint8 [B,H,W,3] images, float32 [B,H,W] labels)."""
    batch = {k: torch.from_numpy(np.stack([r[k] for r in records])) for k in ("left", "center", "right")}
    for k in ("disparity", "ao"):
        batch[k] = torch.from_numpy(np.stack([r[k] for r in records]).astype(np.float32))
    return batch


def as_views(batch: dict) -> tuple[torch.Tensor, ...]:
    """(left, center, right) float [B,3,H,W] in [0,1] and (disparity, ao) [B,1,H,W]."""
    images = [batch[k].permute(0, 3, 1, 2).float() / 255 for k in ("left", "center", "right")]
    return (*images, batch["disparity"].unsqueeze(1), batch["ao"].unsqueeze(1))


@pytest.fixture(scope="module")
def triplets(tmp_path_factory):
    return stack(render_triplets(tmp_path_factory.mktemp("scene") / "room"))


def test_zero_disparity_warp_is_exact():
    image = torch.rand(2, 3, 9, 17)
    for side in ("left", "right"):
        warped, valid = warp(image, torch.zeros(2, 1, 9, 17), side)
        assert torch.equal(warped, image)
        assert valid.all()


def test_warp_shifts_interpolates_and_flags_out_of_view():
    image = torch.rand(1, 3, 5, 20)
    warped, valid = warp(image, torch.full((1, 1, 5, 20), 3.0), "right")  # reads x - 3
    assert torch.allclose(warped[..., 3:], image[..., :-3])
    assert not valid[..., :3].any() and valid[..., 3:].all()
    warped, valid = warp(image, torch.full((1, 1, 5, 20), 3.0), "left")   # reads x + 3
    assert torch.allclose(warped[..., :-3], image[..., 3:])
    assert valid[..., :-3].all() and not valid[..., -3:].any()
    half, _ = warp(image, torch.full((1, 1, 5, 20), 0.5), "left")
    assert torch.allclose(half[..., :-1], 0.5 * (image[..., :-1] + image[..., 1:]))


def test_warp_rejects_bad_side_and_shape():
    with pytest.raises(ValueError, match="side"):
        warp(torch.rand(1, 3, 4, 4), torch.zeros(1, 1, 4, 4), "up")
    with pytest.raises(ValueError, match="disparity"):
        warp(torch.rand(2, 3, 4, 4), torch.zeros(2, 4, 4), "left")


def test_photometric_distance_zero_on_identity_and_bounded():
    a, b = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    assert photometric_distance(a, a).abs().max() < 1e-5
    d = photometric_distance(a, b)
    assert d.shape == (2, 1, 16, 16)
    assert (d >= 0).all() and (d <= 1).all() and d.mean() > 0.1
    # beta = 0 is the mean absolute difference over channels
    assert torch.allclose(photometric_distance(a, b, beta=0.0), (a - b).abs().mean(1, keepdim=True))


@pytest.mark.parametrize("window", [1, 3, 5, 7])
def test_window_mean_is_the_reflection_padded_box_average_and_its_gradient(window):
    pad = window // 2
    x = torch.rand(2, 3, 13, 21, dtype=torch.float64, requires_grad=True)
    reference = torch.nn.functional.avg_pool2d(torch.nn.functional.pad(x, (pad,) * 4, mode="reflect"), window, 1)
    assert torch.allclose(window_mean(x, window), reference, atol=1e-12)
    assert torch.autograd.gradcheck(lambda t: window_mean(t, window).square(), (x,))


def test_photometric_distance_with_reused_statistics_of_the_first_image():
    a, b = torch.rand(2, 3, 16, 24), torch.rand(2, 3, 16, 24)
    assert torch.equal(photometric_distance(a, b, a_stats=window_stats(a)), photometric_distance(a, b))


def _random_inputs(b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    images = [torch.rand(b, 3, 24, 40, generator=g) for _ in range(3)]
    labels = 8 * torch.rand(b, 1, 24, 40, generator=g)
    ao = torch.rand(b, 1, 24, 40, generator=g)
    preds = [8 * torch.rand(b, 1, 24, 40, generator=g) for _ in range(3)]
    return preds, images, labels, ao


@pytest.mark.parametrize("row", ["A", "C", "E", "F", "G", "H", "I"])
def test_batch_of_two_is_the_mean_of_two_singles(row):
    config = LOSS_ROWS[row]
    preds, (left, center, right), labels, ao = _random_inputs(2)
    both, _ = ns_loss(preds, left, center, right, labels, ao, config)
    singles = [ns_loss([p[i:i + 1] for p in preds], left[i:i + 1], center[i:i + 1], right[i:i + 1],
                       labels[i:i + 1], ao[i:i + 1], config)[0] for i in range(2)]
    assert torch.allclose(both, (singles[0] + singles[1]) / 2, rtol=1e-5)


def test_shape_mismatch_is_an_error_not_a_broadcast():
    preds, (left, center, right), labels, ao = _random_inputs(2)
    with pytest.raises(ValueError, match="ao"):
        ns_loss(preds, left, center, right, labels, ao[:, 0], LossConfig())   # [B,H,W]
    with pytest.raises(ValueError, match="predictions"):
        ns_loss([p[:, 0] for p in preds], left, center, right, labels, ao, LossConfig())


@pytest.mark.parametrize("row", ["A", "C"])
def test_true_disparity_beats_its_negation_and_shifts(triplets, row):
    left, center, right, disparity, ao = as_views(triplets)
    config = LOSS_ROWS[row]

    def loss(d):
        return float(ns_loss([d], left, center, right, None, None, config)[0])

    at_truth = loss(disparity)
    assert at_truth < loss(-disparity)
    assert at_truth < loss(disparity + 2)
    assert at_truth < loss(disparity - 2)


def test_out_of_view_pixels_do_not_contribute():
    """A textured center, its exact right (and left) views shifted by 6 px: at the true disparity
    every in-view pixel reconstructs exactly; out-of-view pixels are excluded (not black), get no
    gradient, and the triplet loss covers each side's out-of-view pixels with the other side."""
    g = torch.Generator().manual_seed(1)
    wide = torch.rand(1, 3, 16, 60 + 12, generator=g)
    left, center, right = wide[..., :-12], wide[..., 6:-6], wide[..., 12:]   # right[x - 6] = center[x]
    disparity = torch.full((1, 1, 16, 60), 6.0, requires_grad=True)
    pair = dataclasses.replace(LOSS_ROWS["A"], automask=False)
    loss, _ = ns_loss([disparity], left, center, right, None, None, pair)
    loss.backward()
    assert disparity.grad[..., :6].abs().max() == 0          # x - 6 < 0: out of view
    assert disparity.grad[..., 10:].abs().sum() > 0
    blackened = photometric_distance(center, torch.where(torch.arange(60) < 6, 0.0, center))
    gamma = pair.gamma_3rho
    assert float(loss.detach()) < 0.25 * gamma * float(blackened.mean())   # far below a black border
    assert float(loss.detach()) < 0.05 * gamma * float(photometric_distance(center, right).mean())  # and d = 0
    triplet = dataclasses.replace(LOSS_ROWS["C"], automask=False)
    d = disparity.detach().clone().requires_grad_(True)
    loss3, _ = ns_loss([d], left, center, right, None, None, triplet)
    loss3.backward()
    assert d.grad[..., :6].abs().sum() > 0                   # covered by the left view
    assert float(loss3.detach()) <= float(loss.detach()) + 1e-6


def test_ao_below_threshold_removes_the_disparity_term():
    g = torch.Generator().manual_seed(2)
    labels = 1 + 8 * torch.rand(1, 1, 8, 16, generator=g)
    ao = torch.ones(1, 1, 8, 16)
    ao[..., :8] = 0.3                                        # left half below th = 0.5
    images = [torch.rand(1, 3, 8, 16, generator=g) for _ in range(3)]
    pred = labels.clone()
    pred[..., :8] += 5.0                                     # wrong only where AO is low
    for row in ("F", "I"):
        d = pred.clone().requires_grad_(True)
        _, figures = ns_loss([d], *images, labels, ao, LOSS_ROWS[row])
        assert figures["disparity"] == pytest.approx(0.0, abs=1e-6)
        ns_loss([d], *images, labels, ao, dataclasses.replace(LOSS_ROWS[row], photometric="none"))[0].backward()
        assert d.grad[..., :8].abs().max() == 0
    _, unfiltered = ns_loss([pred], *images, labels, ao, LOSS_ROWS["E"])   # no AO filter
    assert unfiltered["disparity"] == pytest.approx(2.5, rel=1e-5)        # 5 px on half the pixels


def test_eta_weights_disparity_by_ao_and_photometric_by_its_complement():
    g = torch.Generator().manual_seed(4)
    images = [torch.rand(1, 3, 8, 16, generator=g) for _ in range(3)]
    labels = torch.full((1, 1, 8, 16), 4.0)
    ao = torch.full((1, 1, 8, 16), 0.8)
    pred = torch.full((1, 1, 8, 16), 5.0)
    full = dataclasses.replace(LOSS_ROWS["I"], automask=False)
    loss, figures = ns_loss([pred], *images, labels, ao, full)
    photometric_only, ph = ns_loss([pred], *images, None, None, dataclasses.replace(LOSS_ROWS["C"], automask=False))
    assert figures["disparity"] == pytest.approx(0.8, rel=1e-5)            # AO * |5 - 4|
    assert float(loss) == pytest.approx(0.8 + 0.2 * float(photometric_only), rel=1e-4)


def test_sequence_weights_and_their_use():
    assert sequence_weights(1) == [1.0]
    w = sequence_weights(16)
    assert w[-1] == 1.0 and w[0] == pytest.approx(0.9 ** 15)
    assert w[-2] == pytest.approx(0.9)
    assert sequence_weights(3, kind="halving") == [0.25, 0.5, 1.0]
    preds, (left, center, right), labels, ao = _random_inputs(1)
    config = LOSS_ROWS["I"]
    total, _ = ns_loss(preds, left, center, right, labels, ao, config)
    parts = [ns_loss([p], left, center, right, labels, ao, config)[0] for p in preds]
    weights = sequence_weights(3)
    assert torch.allclose(total, sum(wt * part for wt, part in zip(weights, parts)), rtol=1e-5)


def test_invalid_labels_are_zeroed():
    labels = torch.tensor([[[[2.0, float("inf"), 600.0, -1.0, float("nan"), 3.0]]]])
    ao = torch.tensor([[[[1.0, 1.0, 1.0, 1.0, 1.0, 0.5]]]])                # AO <= 0.5 drops the label
    pred = torch.zeros(1, 1, 1, 6)
    images = [torch.rand(1, 3, 1, 6) for _ in range(3)]
    config = LossConfig(photometric="none", eta="threshold")
    _, figures = ns_loss([pred], *images, labels, ao, config)
    assert figures["disparity"] == pytest.approx(2.0 / 6)


def test_config_rejects_a_loss_without_terms():
    with pytest.raises(ValueError, match="no term"):
        LossConfig(photometric="none", proxy=None)


def test_sgm_proxy_labels_match_the_exact_disparity(triplets):
    from learner.proxy import sgm_labels
    left, center, right, disparity, _ = as_views(triplets)
    labels, confidence = sgm_labels(center, right, num_disparities=32)
    both, both_conf = sgm_labels(center, right, left, num_disparities=32)
    assert labels.shape == disparity.shape and set(confidence.unique().tolist()) <= {0.0, 1.0}
    valid = confidence > 0
    assert valid.float().mean() > 0.5
    assert (labels - disparity).abs()[valid].median() < 1.0
    assert (both_conf > 0).float().mean() >= valid.float().mean() - 0.05
    for row in ("B", "D"):
        source = (labels, confidence) if row == "B" else (both, both_conf)
        loss, _ = ns_loss([disparity], left, center, right, *source, LOSS_ROWS[row])
        wrong, _ = ns_loss([disparity + 3], left, center, right, *source, LOSS_ROWS[row])
        assert float(loss) < float(wrong)


def half_wrong_triplet(shift: int = 6, error: float = 4.0):
    """A textured center with exact left/right views shifted by `shift` px, its label exact on
    the left half and `error` px too large on the right half; the two top rows' labels (200 px)
    leave the image in both side views. -> (left, center, right, label, ao = 1)."""
    g = torch.Generator().manual_seed(5)
    height, width = 24, 80
    wide = torch.rand(1, 3, height, width + 2 * shift, generator=g)
    left, center, right = wide[..., :-2 * shift], wide[..., shift:-shift], wide[..., 2 * shift:]
    label = torch.full((1, 1, height, width), float(shift))
    label[..., width // 2:] += error
    label[..., :2, :] = 200.0
    return left, center, right, label, torch.ones(1, 1, height, width)


def test_warp_confidence_is_high_where_the_label_explains_the_center_and_low_where_not():
    left, center, right, label, _ = half_wrong_triplet()
    c = warp_confidence(left, center, right, label, LossConfig())
    assert c.shape == label.shape and (c >= 0).all() and (c <= 1).all()
    seen = c[..., 5:, :]                # SSIM's 7x7 windows 3 rows clear of the rows out of view
    assert seen[..., :36].min() > 0.95                         # exact label (4 px from the seam)
    assert seen[..., 44:].max() < 0.3 and seen[..., 44:].mean() < 0.1    # 4 px wrong
    assert c[..., :2, :].abs().max() == 0                      # neither side view sees it


def test_confidence_option_replaces_ao_everywhere_it_acted_and_only_the_prediction_gets_gradient():
    left, center, right, label, _ = half_wrong_triplet()
    ao = torch.full_like(label, 0.9)
    ao[..., :, :20] = 0.6
    c = warp_confidence(left, center, right, label, LossConfig())
    pred = label.clone()
    pred[..., 2:, :] = float(6 + 1)                            # 1 px from the exact half's label

    def run(config, confidence, inputs_need_grad=False):
        tensors = [t.clone().requires_grad_(inputs_need_grad) for t in (left, center, right, label, confidence)]
        d = pred.clone().requires_grad_(True)
        loss, figures = ns_loss([d], *tensors, config)
        loss.backward()
        return loss.detach(), figures, d.grad, tensors

    for row in ("F", "I"):
        ao_config = dataclasses.replace(LOSS_ROWS[row], eta="ao")
        paper = run(ao_config, ao)
        for name, expected in (("warp", c), ("ao-warp", ao * c)):
            option = run(dataclasses.replace(ao_config, confidence=name), ao)
            reference = run(ao_config, expected)       # the same loss with that confidence as "AO"
            assert torch.equal(option[0], reference[0]) and torch.equal(option[2], reference[2])
            assert option[1] == reference[1]
            assert not torch.equal(option[0], paper[0])
    # L_disp alone: the wrong half (confidence below confidence_threshold) gives no gradient, the exact one
    # does; the views, labels and AO are constants of the loss
    disparity_only = dataclasses.replace(LOSS_ROWS["F"], eta="ao", confidence="ao-warp")
    _, _, grad, inputs = run(disparity_only, ao, inputs_need_grad=True)
    assert grad[..., 5:, 44:].abs().max() == 0 and grad[..., 5:, :36].abs().min() > 0
    assert all(t.grad is None for t in inputs)


def test_confidence_is_set_in_configs_on_top_of_a_loss_row(tmp_path):
    from nsf.config import ConfigError, load, resolve_preset
    from nsf.jobconfig import load_job
    job = load_job("configs/job-demo.yaml", tmp_path, ["learner.loss.confidence=warp"])
    assert job.learner.loss_row == "I" and job.learner.loss == dataclasses.replace(LOSS_ROWS["I"], confidence="warp")
    train = load(TrainConfig, resolve_preset("tiny", "train"), ["loss_row=F", "loss.confidence=ao-warp"])
    assert train.loss == dataclasses.replace(LOSS_ROWS["F"], confidence="ao-warp")
    assert load(TrainConfig, resolve_preset("tiny", "train")).loss.confidence == "ao"
    with pytest.raises(ConfigError, match="confidence"):
        load(TrainConfig, resolve_preset("tiny", "train"), ["loss.confidence=sharp"])
    with pytest.raises(ValueError, match="not both"):
        TrainConfig(loss_row="I", loss=LossConfig(confidence="warp", gamma_3rho=0.2))


def test_the_label_confidence_threshold_is_the_loss_own_key_apart_from_the_triplet_gate(tmp_path):
    from nsf.config import ConfigError, load, resolve_preset
    from nsf.jobconfig import load_job
    g = torch.Generator().manual_seed(5)
    labels = 1 + 8 * torch.rand(1, 1, 8, 16, generator=g)
    confidence = torch.ones(1, 1, 8, 16)
    confidence[..., :8] = 0.6                                # left half: between the two thresholds
    images = [torch.rand(1, 3, 8, 16, generator=g) for _ in range(3)]
    pred = labels.clone()
    pred[..., :8] += 4.0                                     # wrong only there
    for threshold, expected in ((0.7, 0.0), (0.5, 2.0)):     # dropped, then kept (4 px on half the pixels)
        config = dataclasses.replace(LOSS_ROWS["F"], confidence_threshold=threshold)
        assert ns_loss([pred], *images, labels, confidence, config)[1]["disparity"] == pytest.approx(expected, abs=1e-5)
    assert load(TrainConfig, resolve_preset("paper", "train")).loss.confidence_threshold == 0.5
    with pytest.raises(ConfigError, match="loss.ao_threshold"):
        load(TrainConfig, resolve_preset("tiny", "train"), ["loss.ao_threshold=0.3"])
    job = load_job("configs/job-demo.yaml", tmp_path,
                   ["learner.loss_row=null", "learner.loss.confidence_threshold=0.7"])
    assert job.learner.loss.confidence_threshold == 0.7 and job.workers.triplets.ao_threshold == 0.5
