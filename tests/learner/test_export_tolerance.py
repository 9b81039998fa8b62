"""`nsf export`'s check against PyTorch: the shipped model passes at the card's size with a
tolerance stated against bad-1's 1 px (max and 99th percentile), and a refused export leaves no
file behind (learner/export.py)."""
from __future__ import annotations

import pytest
import torch

import learner.export
from learner.export import TOLERANCE_P99_PX, TOLERANCE_PX
from learner.models import load_checkpoint
from nsf.cli import main
from nsf.modelref import SHIPPED


@pytest.mark.slow
def test_the_shipped_model_exports_at_the_cards_size(tmp_path, capsys):
    import onnxruntime
    out = tmp_path / "ns-tiny.onnx"
    assert main(["export", "--model", "ns-tiny", "--format", "onnx", "--out", str(out), "--size", "640x480"]) == 0
    text = capsys.readouterr().out
    assert f"(tolerance {TOLERANCE_PX} / {TOLERANCE_P99_PX} px" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ns-tiny.onnx"]
    # On a smooth pair the file agrees far inside the tolerance (the random pair is the hard case).
    ramp = torch.linspace(0, 255, 640).expand(1, 3, 480, 640).contiguous()
    left, right = ramp, torch.roll(ramp, -4, dims=3)
    (exported,) = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(
        ["disparity"], {"left": left.numpy(), "right": right.numpy()})
    model, _ = load_checkpoint(SHIPPED / "ns-tiny.pt")
    with torch.no_grad():
        reference = model(left, right, iters=model.config.test_iters)[-1]
    assert float((torch.from_numpy(exported) - reference).abs().max()) <= TOLERANCE_PX


@pytest.mark.slow
def test_a_refused_export_leaves_no_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(learner.export, "TOLERANCE_P99_PX", 0.0)   # nothing agrees bit for bit at 12 iters
    out = tmp_path / "ns-tiny.onnx"
    assert main(["export", "--model", "ns-tiny", "--format", "onnx", "--out", str(out), "--size", "128x64"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs from PyTorch" in err[0] and f"not written to {out}" in err[0], err
    assert not list(tmp_path.iterdir())
    out.write_bytes(b"an earlier export")                          # an earlier file at --out is not replaced
    assert main(["export", "--model", "ns-tiny", "--format", "onnx", "--out", str(out), "--size", "128x64"]) == 2
    assert out.read_bytes() == b"an earlier export" and len(list(tmp_path.iterdir())) == 1
