"""RAFT-Stereo models: shapes, sign convention, correlation lookups, BN freezing, presets, checkpoints."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from common.config import ConfigError
from learner.errors import LearnerError
from learner.models import MODEL_CONFIGS, build_model, describe, load_checkpoint, save_checkpoint
from learner.models.corr import AllPairsCorr, LeanCorr


def _pair(b=2, h=64, w=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g) * 255, torch.rand(b, 3, h, w, generator=g) * 255


def _shifted_texture_pair(shift: int, h=64, w=128, seed=0):
    """left(x) = right(x - shift): a smooth random texture seen with a constant disparity."""
    g = torch.Generator().manual_seed(seed)
    texture = F.avg_pool2d(torch.rand(1, 3, h, w + 64, generator=g), 3, 1, 1) * 255
    return texture[..., 32:32 + w], texture[..., 32 + shift:32 + shift + w]


@pytest.mark.parametrize("preset, b, h, w, iters", [("tiny", 2, 64, 128, 3), ("tiny-quarter", 1, 32, 64, 2),
                                                    ("raft-stereo-realtime", 1, 32, 64, 2),
                                                    ("raft-stereo", 1, 32, 64, 2)])
def test_forward_returns_one_full_resolution_map_per_iteration(preset, b, h, w, iters):
    torch.manual_seed(0)
    model = build_model(preset).eval()
    left, right = _pair(b, h, w)
    with torch.no_grad():
        preds = model(left, right, iters=iters)
        final = model(left, right, iters=iters, final_only=True)
    assert len(preds) == iters
    assert all(p.shape == (b, 1, h, w) and p.dtype == torch.float32 for p in preds)
    assert len(final) == 1 and torch.allclose(final[0], preds[-1])
    assert not torch.allclose(preds[0], preds[-1])  # iterations refine the estimate


def test_default_iterations_follow_train_and_test_mode():
    model = build_model("tiny", train_iters=2, test_iters=3)
    left, right = _pair(b=1)
    with torch.no_grad():
        assert len(model.train()(left, right)) == 2
        assert len(model.eval()(left, right)) == 3


def test_lookup_reads_the_right_image_at_x_minus_d():
    """On a pair with a known positive disparity, the model's own lookup positions (x - d, from
    untrained but translation-equivariant features) put the correlation peak on the centre tap."""
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    shift = 2 * model.factor  # two coarse-grid pixels
    left, right = _shifted_texture_pair(shift)
    with torch.no_grad():
        fmaps = model.fnet(torch.cat([2 * left / 255 - 1, 2 * right / 255 - 1]))
        corr = AllPairsCorr(fmaps[:1], fmaps[1:], levels=1, radius=4)
        d = torch.full((1, 1) + fmaps.shape[-2:], 2.0)
        peak_true = corr(model.right_columns(d)).argmax(dim=1)[..., 3:-3]  # interior columns
        peak_negated = corr(model.right_columns(-d)).argmax(dim=1)[..., 3:-3]
    assert (peak_true == 4).float().mean() > 0.5  # ~0.64 measured; chance is 1/9
    assert (peak_negated == 4).float().mean() < 0.1  # ~0.05 measured


def test_output_is_the_coarse_disparity_scaled_to_full_resolution_pixels():
    """A head that adds +0.5 coarse pixels per step gives +0.5 * factor * iters full-res pixels."""
    model = build_model("tiny").eval()
    last = model.update.disp_head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(0.5)
        preds = model(*_pair(b=1), iters=3)
    f = model.factor
    for i, p in enumerate(preds, start=1):  # interior: away from the zero padding of the upsampler
        assert torch.allclose(p[..., f:-f, f:-f], torch.tensor(0.5 * f * i), atol=1e-4)


def test_gradient_reaches_every_part_of_the_network():
    torch.manual_seed(0)
    model = build_model("tiny").train()
    preds = model(*_pair(b=2), iters=2)
    sum(p.mean() for p in preds).backward()
    for name in ("cnet", "fnet", "context_gates", "update"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name


def _reference_lookup(fmap1, fmap2, positions, levels, radius):
    """Slow, direct definition: pooled all-pairs volume, zero-padded, sampled with np.interp."""
    b, c, h, w1 = fmap1.shape
    vol = np.einsum("chw,chv->hwv", fmap1[0].numpy(), fmap2[0].numpy()) / np.sqrt(c)
    out = np.zeros((levels * (2 * radius + 1), h, w1))
    pad = 2 * radius + 64
    for lvl in range(levels):
        for y in range(h):
            for x in range(w1):
                row = np.pad(vol[y, x], pad)
                p = (positions[0, 0, y, x].item() + 0.5) / 2 ** lvl - 0.5
                taps = p + np.arange(-radius, radius + 1)
                out[lvl * (2 * radius + 1):(lvl + 1) * (2 * radius + 1), y, x] = np.interp(
                    taps + pad, np.arange(len(row)), row)
        vol = vol[..., : vol.shape[-1] // 2 * 2].reshape(h, w1, -1, 2).mean(-1)
    return out


def test_corr_lookups_match_the_direct_definition_and_each_other():
    g = torch.Generator().manual_seed(0)
    fmap1, fmap2 = torch.randn(1, 8, 3, 21, generator=g), torch.randn(1, 8, 3, 21, generator=g)
    positions = torch.rand(1, 1, 3, 21, generator=g) * 34 - 6  # includes columns outside the image
    full = AllPairsCorr(fmap1, fmap2, levels=4, radius=4)(positions)
    lean = LeanCorr(fmap1, fmap2, levels=4, radius=4)(positions)
    assert full.shape == (1, 36, 3, 21)
    np.testing.assert_allclose(full[0].numpy(), _reference_lookup(fmap1, fmap2, positions, 4, 4), atol=1e-5)
    assert (full - lean).abs().max() < 1e-4


def test_lean_and_all_pairs_models_agree():
    torch.manual_seed(0)
    full = build_model("tiny").eval()
    lean = build_model("tiny", corr="lean").eval()
    lean.load_state_dict(full.state_dict())
    left, right = _pair(b=1)
    with torch.no_grad():
        a, b = full(left, right, iters=3)[-1], lean(left, right, iters=3)[-1]
    assert (a - b).abs().max() < 1e-4


@pytest.mark.parametrize("preset, overrides", [("tiny", {}), ("psmnet", {"max_disparity": 16}),
                                              ("cfnet", {"max_disparity": 32, "channels": 8, "samples": (2, 2)})])
def test_frozen_batchnorm_stays_frozen_in_train_mode(preset, overrides):
    def batchnorms(model):
        return [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    left, right = _pair(b=2, h=32, w=64)
    model = build_model(preset, **overrides).freeze_bn().train()
    before = [m.running_mean.clone() for m in batchnorms(model)]
    model(left, right, iters=1)
    assert before and not any(m.training for m in batchnorms(model)) and model.training
    assert all(torch.equal(b, m.running_mean) for b, m in zip(before, batchnorms(model)))
    control = build_model(preset, **overrides).train()  # without freezing the statistics move
    control(left, right, iters=1)
    assert not torch.equal(batchnorms(control)[0].running_mean, before[0])


def test_presets_parameter_counts_and_description():
    assert set(MODEL_CONFIGS) >= {"raft-stereo", "raft-stereo-realtime", "tiny"}
    paper = describe("raft-stereo")
    assert abs(paper["params"] - 11.1e6) / 11.1e6 < 0.05
    assert (paper["n_downsample"], paper["train_iters"], paper["test_iters"]) == (2, 22, 32)
    rt = describe("raft-stereo-realtime")
    assert (rt["n_downsample"], rt["n_gru_layers"], rt["shared_backbone"], rt["slow_fast_gru"], rt["test_iters"]) == (
        3, 2, True, True, 7)
    assert describe("tiny")["params"] < paper["params"] / 10
    assert describe("tiny-quarter")["n_downsample"] == 2


def test_bad_model_inputs_are_one_line_errors():
    with pytest.raises(LearnerError, match="unknown model preset"):
        build_model("raft-stereo-huge")
    with pytest.raises(ConfigError, match=r"^raft-stereo model options: n_layers: unknown key \(known: .*n_gru_layers"):
        build_model("tiny", n_layers=3)
    model = build_model("tiny")
    with pytest.raises(LearnerError, match="multiple of 8"):
        model(*_pair(b=1, h=60, w=128))
    with pytest.raises(LearnerError, match=r"\[B,3,H,W\]"):
        model(torch.zeros(1, 3, 64, 128), torch.zeros(1, 3, 64, 136))
    # 1/8 grid, 4 correlation levels: 56 px leave the last level no column, 64 px are enough
    with pytest.raises(LearnerError, match="width 56 px is too small for this network: its 4-level correlation "
                                           "pyramid needs at least 64 px"):
        model(*_pair(b=1, h=32, w=56))
    assert model(*_pair(b=1, h=32, w=64))[-1].shape == (1, 1, 32, 64)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    model = build_model("tiny", test_iters=4).eval()
    info = {"step": 7, "metrics": {"epe": 1.25}, "note": "x", "ema": torch.ones(3)}
    path = save_checkpoint(tmp_path / "ck" / "model.pt", model, info)
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temp file left behind
    raw = torch.load(path, weights_only=True)
    assert raw["preset"] == "tiny" and raw["model_config"]["test_iters"] == 4
    loaded, info2 = load_checkpoint(path)
    assert loaded.config_name == "tiny" and loaded.config == model.config and not loaded.training
    assert info2["step"] == 7 and info2["metrics"] == {"epe": 1.25} and torch.equal(info2["ema"], torch.ones(3))
    left, right = _pair(b=1)
    with torch.no_grad():
        assert torch.equal(model(left, right)[-1], loaded(left, right)[-1])


def test_model_configs_stored_by_earlier_versions_still_load(tmp_path):
    # The tiny preset's model_config as checkpoints have stored it from the start (every field,
    # encoder_dims a list): the writer still writes exactly that, and the reader reads it back.
    stored = {"n_downsample": 3, "n_gru_layers": 2, "hidden_dim": 32, "encoder_dims": [16, 24, 32],
              "feature_dim": 64, "motion_dim": 32, "motion_width": 32, "head_dim": 64, "corr_levels": 4,
              "corr_radius": 4, "corr": "all-pairs", "shared_backbone": False, "slow_fast_gru": False,
              "train_iters": 8, "test_iters": 12, "mixed_precision": False, "channels_last": False}
    path = save_checkpoint(tmp_path / "model.pt", build_model("tiny"))
    payload = torch.load(path, weights_only=True)
    assert payload["model_config"] == stored
    payload["model_config"] = dict(stored, encoder_dims=(16, 24, 32))     # a tuple, as dataclasses.asdict gives
    torch.save(payload, path)
    assert load_checkpoint(path)[0].config == MODEL_CONFIGS["tiny"]
    payload["model_config"] = dict(stored, n_layers=3)                     # a key no version wrote
    torch.save(payload, path)
    with pytest.raises(LearnerError, match=rf"checkpoint {path} has an unusable model_config \(model_config: "
                                           r"n_layers: unknown key"):
        load_checkpoint(path)


def test_foreign_or_corrupt_checkpoints_are_one_line_errors(tmp_path):
    other = tmp_path / "other.pt"
    torch.save(torch.nn.Linear(3, 2).state_dict(), other)  # another model's plain state dict
    with pytest.raises(LearnerError, match="not an NS-Factory stereo checkpoint"):
        load_checkpoint(other)
    corrupt = tmp_path / "corrupt.pt"
    save_checkpoint(corrupt, build_model("tiny"))
    corrupt.write_bytes(corrupt.read_bytes()[:5000])  # truncated
    with pytest.raises(LearnerError, match="corrupt"):
        load_checkpoint(corrupt)
    mismatched = tmp_path / "mismatched.pt"
    save_checkpoint(mismatched, build_model("tiny"))
    payload = torch.load(mismatched, weights_only=True)
    payload["model_config"]["hidden_dim"] = 48
    torch.save(payload, mismatched)
    with pytest.raises(LearnerError, match="does not match"):
        load_checkpoint(mismatched)
    with pytest.raises(LearnerError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_psmnet_preset_outputs_and_cost_volume_convention(tmp_path):
    psm = describe("psmnet")
    assert psm["max_disparity"] == 256 and abs(psm["params"] - 5.22e6) / 5.22e6 < 0.05
    torch.manual_seed(0)
    model = build_model("psmnet", max_disparity=32).train()
    left, right = _pair(b=1, h=32, w=64)
    preds = model(left, right, iters=5)  # iters is ignored by PSMNet
    assert len(preds) == 3 and all(p.shape == (1, 1, 32, 64) for p in preds)
    sum(p.mean() for p in preds).backward()
    assert all(p.grad is not None for p in model.parameters())
    # Level d pairs left column x with right column x - d (positive disparity), zero where x < d.
    f_left, f_right = torch.randn(1, 4, 2, 12), torch.randn(1, 4, 2, 12)
    volume = model._cost_volume(f_left, f_right)  # [1,8,8,2,12]
    assert torch.equal(volume[:, 4:, 3, :, 5], f_right[..., 2]) and torch.equal(volume[:, :4, 3, :, 5], f_left[..., 5])
    assert not volume[:, :, 3, :, :3].any()
    path = save_checkpoint(tmp_path / "psm.pt", model.eval(), {"step": 1})
    loaded, _ = load_checkpoint(path)
    assert isinstance(loaded, type(model)) and loaded.config == model.config
    with torch.no_grad():
        assert torch.equal(model(left, right)[-1], loaded(left, right)[-1])
        assert len(loaded(left, right)) == 1
