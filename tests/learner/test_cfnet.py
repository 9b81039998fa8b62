"""CFNet: outputs per stage, cost-volume and warping conventions, the uncertainty-set search range,
overfitting one pair, checkpoints (full and weights-only) and ONNX export, on a small config."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from learner.errors import LearnerError
from learner.export import TOLERANCE_PX, export_model
from learner.losses import sequence_weights
from learner.models import build_model, describe, load_checkpoint, save_checkpoint, weights_only
from learner.models.cfnet import fused_volume, read_right

SMALL = dict(max_disparity=32, channels=8, samples=(2, 2))  # 4 samples per cascade stage


def _pair(b=1, h=64, w=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g) * 255, torch.rand(b, 3, h, w, generator=g) * 255


def _layered_pair(h=32, w=64, back=3, front=9, seed=0):
    """A textured rectangle at disparity ``front`` over a textured background at ``back``, seen by
    both views (right(x - d) = left(x); the rectangle occludes the background) -> (left, right, truth)."""
    g = torch.Generator().manual_seed(seed)
    pad = 16
    bg, fg = (F.avg_pool2d(torch.rand(1, 3, h, w + 2 * pad, generator=g), 3, 1, 1) * 255 for _ in range(2))
    inside = torch.zeros(1, 1, h, w + 2 * pad, dtype=torch.bool)
    inside[..., h // 4:3 * h // 4, pad + w // 4:pad + w // 2] = True
    x = torch.arange(w) + pad  # left-view columns on the padded strip
    left = torch.where(inside[..., x], fg[..., x], bg[..., x])
    right = torch.where(inside[..., x + front], fg[..., x + front], bg[..., x + back])
    return left, right, torch.where(inside[..., x], float(front), float(back))


def test_cfnet_preset_size_and_outputs_per_stage_in_train_and_eval_mode():
    cf = describe("cfnet")
    assert (cf["arch"], cf["max_disparity"], cf["channels"], cf["samples"]) == ("cfnet", 256, 32, [14, 10])
    assert abs(cf["params"] - 22.24e6) / 22.24e6 < 0.01
    torch.manual_seed(0)
    model = build_model("cfnet", **SMALL).train()
    left, right = _pair(b=2)
    preds = model(left, right, iters=5)  # iters is ignored by CFNet
    assert len(preds) == 3 and all(p.shape == (2, 1, 64, 128) and p.dtype == torch.float32 for p in preds)
    assert all((p >= 0).all() and (p <= 32).all() and p.max() > 0 for p in preds)  # positive, within d_max
    sum(p.mean() for p in preds).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
    model.eval()
    with torch.no_grad():
        final = model(left, right)
        assert len(final) == 1 and final[0].shape == (2, 1, 64, 128) and (final[0] >= 0).all()
        assert torch.equal(model.train()(left, right, final_only=True)[0], model(left, right)[-1])


def test_bad_cfnet_configs_and_inputs_are_one_line_errors():
    with pytest.raises(LearnerError, match="multiple of 32"):
        build_model("cfnet", max_disparity=48)
    with pytest.raises(LearnerError, match=r"N \+ 2 a multiple of 4"):
        build_model("cfnet", samples=(14, 11))
    model = build_model("cfnet", **SMALL)
    with pytest.raises(LearnerError, match="multiples of 32"):
        model(*_pair(h=48, w=64))


def test_fused_volume_pairs_left_x_with_right_x_minus_d():
    g = torch.Generator().manual_seed(0)
    gl, gr, cl, cr = (torch.randn(1, 4, 2, 12, generator=g) for _ in range(4))
    volume = fused_volume((gl, cl), (gr, cr), levels=6, groups=2)  # [1, 2 + 8, 6, 2, 12]
    assert volume.shape == (1, 10, 6, 2, 12)
    expected = (gl[..., 5] * gr[..., 2]).view(1, 2, 2, 2).mean(dim=2)  # level 3 at column 5
    assert torch.allclose(volume[:, :2, 3, :, 5], expected)
    assert torch.equal(volume[:, 2:6, 3, :, 5], cl[..., 5]) and torch.equal(volume[:, 6:, 3, :, 5], cr[..., 2])
    assert not volume[:, :, 3, :, :3].any()


def test_right_features_are_read_at_x_minus_d_with_linear_interpolation():
    g = torch.Generator().manual_seed(0)
    right = torch.randn(1, 3, 1, 8, generator=g)
    samples = torch.tensor([2.0, 2.5]).view(1, 2, 1, 1).expand(1, 2, 1, 8)
    out = read_right(right, samples)  # [1,3,2,1,8]
    assert torch.allclose(out[:, :, 0, :, 2:], right[..., :6]) and not out[:, :, 0, :, :2].any()
    assert torch.allclose(out[:, :, 1, :, 3:], 0.5 * right[..., :5] + 0.5 * right[..., 1:6])
    assert torch.allclose(out[:, :, 1, :, 2], 0.5 * right[..., 0]) and not out[:, :, 1, :, :2].any()


def test_uncertainty_sets_the_cascade_search_range():
    """Range d +- ((gamma+1) u + beta) of the previous stage, doubled to this scale, widened to N+1
    pixels when narrower, clipped to [0, d_max/s]; N+2 evenly spaced samples over it."""
    stage = build_model("cfnet", **SMALL).stages[0]  # 1/4 scale, N = 2
    d, u = torch.full((1, 1, 2, 3), 3.0), torch.ones(1, 1, 2, 3)
    with torch.no_grad():
        stage.gamma.fill_(1.0)
        stage.beta.fill_(0.5)
        wide = stage.samples(d, u, max_disparity=8.0)  # [0.5, 5.5] -> [1, 11] -> clipped to [1, 8]
        stage.gamma.zero_()
        stage.beta.zero_()
        narrow = stage.samples(d, u * 0, max_disparity=8.0)  # [6, 6] -> widened to [4.5, 7.5]
    assert wide.shape == (1, 4, 4, 6)
    assert torch.allclose(wide[0, :, 0, 0], torch.tensor([1.0, 1 + 7 / 3, 1 + 14 / 3, 8.0]))
    assert torch.allclose(narrow[0, :, 3, 5], torch.tensor([4.5, 5.5, 6.5, 7.5]))


def test_small_cfnet_overfits_one_layered_pair():
    torch.manual_seed(0)
    left, right, truth = _layered_pair()
    model = build_model("cfnet", **SMALL).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    weights = sequence_weights(3, kind="halving")
    losses = []
    for _ in range(15):
        preds = model(left, right)
        loss = sum(w * (p - truth).abs().mean() for w, p in zip(weights, preds))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[0] > 5.0 and losses[-1] < 0.25 * losses[0]
    final = preds[-1].detach()
    front = truth > 5
    assert float(final[front].mean() - final[~front].mean()) > 3.0  # the rectangle stands out (truth: 6)


def test_cfnet_checkpoints_weights_only_and_onnx_export(tmp_path):
    torch.manual_seed(0)
    model = build_model("cfnet", **SMALL)
    model(*_pair(b=2, h=32, w=64))  # move the BatchNorm statistics off their initial values
    model.eval()
    path = save_checkpoint(tmp_path / "cf.pt", model, {"step": 3, "optimizer": {"lr": torch.ones(1)}})
    slim = weights_only(path, tmp_path / "cf-weights.pt")
    left, right = _pair(h=32, w=64, seed=1)
    for file in (path, slim):
        loaded, info = load_checkpoint(file)
        assert loaded.arch == "cfnet" and loaded.config_name == "cfnet" and loaded.config == model.config
        assert info["step"] == 3 and ("optimizer" in info) == (file == path)
        with torch.no_grad():
            assert torch.equal(model(left, right)[-1], loaded(left, right)[-1])
    report = export_model(loaded, "onnx", tmp_path / "cf.onnx", 32, 64)
    assert report.max_abs_diff <= TOLERANCE_PX
    with pytest.raises(LearnerError, match="multiples of 32"):
        export_model(loaded, "onnx", tmp_path / "bad.onnx", 48, 64)
