"""`nsf export`'s check against PyTorch: the shipped model passes at the card's size with a
tolerance stated against bad-1's 1 px (max and 99th percentile), and a refused export leaves no
file behind (learner/export.py)."""
from __future__ import annotations

import pytest
import torch

import learner.export
from learner.export import TOLERANCE_P99_PX, TOLERANCE_PX, textured_pair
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
    # On a textured pair the export did not check (another seed) the file agrees within the tolerance too.
    left, right = textured_pair(480, 640, seed=7)
    (exported,) = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(
        ["disparity"], {"left": left.numpy(), "right": right.numpy()})
    model, _ = load_checkpoint(SHIPPED / "ns-tiny.pt")
    with torch.no_grad():
        reference = model(left, right, iters=model.config.test_iters)[-1]
    assert float((torch.from_numpy(exported) - reference).abs().max()) <= TOLERANCE_PX


@pytest.mark.slow
def test_a_refused_export_leaves_no_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(learner.export, "TOLERANCE_PX", -1.0)      # no difference is within it: every export refused
    out = tmp_path / "ns-tiny.onnx"
    assert main(["export", "--model", "ns-tiny", "--format", "onnx", "--out", str(out), "--size", "128x64"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs from PyTorch" in err[0] and f"not written to {out}" in err[0], err
    assert not list(tmp_path.iterdir())
    out.write_bytes(b"an earlier export")                          # an earlier file at --out is not replaced
    assert main(["export", "--model", "ns-tiny", "--format", "onnx", "--out", str(out), "--size", "128x64"]) == 2
    assert out.read_bytes() == b"an earlier export" and len(list(tmp_path.iterdir())) == 1
