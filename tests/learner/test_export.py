"""Export of the tiny preset to ONNX (checked with onnxruntime) and TorchScript, API and CLI."""
from __future__ import annotations

import pytest
import torch

from learner.errors import LearnerError
from learner.export import TOLERANCE_PX, export_model
from learner.models import build_model, save_checkpoint
from nsf.cli import main


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("export") / "tiny.pt", build_model("tiny"))


def test_onnx_export_matches_pytorch_on_a_new_pair(tmp_path, checkpoint):
    import onnxruntime
    from learner.models import load_checkpoint
    model, _ = load_checkpoint(checkpoint)
    report = export_model(model, "onnx", tmp_path / "tiny.onnx", 64, 128, iters=4)
    assert report.max_abs_diff <= TOLERANCE_PX
    g = torch.Generator().manual_seed(5)  # a pair the exporter never saw
    left, right = (torch.rand(1, 3, 64, 128, generator=g) * 255 for _ in range(2))
    session = onnxruntime.InferenceSession(str(report.path), providers=["CPUExecutionProvider"])
    (out,) = session.run(["disparity"], {"left": left.numpy(), "right": right.numpy()})
    with torch.no_grad():
        ref = model(left, right, iters=4)[-1]
    assert out.shape == (1, 1, 64, 128)
    assert float((torch.from_numpy(out) - ref).abs().max()) <= TOLERANCE_PX
    assert float(ref.abs().max()) > 0.01  # a non-trivial output was compared


def test_cli_exports_torchscript_and_reports_the_difference(tmp_path, checkpoint, capsys):
    out = tmp_path / "tiny.ts"
    code = main(["export", "--model", str(checkpoint), "--format", "torchscript", "--out", str(out),
                 "--size", "128x64", "--iters", "3"])           # WIDTHxHEIGHT
    assert code == 0
    text = capsys.readouterr().out
    assert "max abs difference vs PyTorch" in text and "3 iters" in text
    assert "input 128x64: [1,3,64,128]" in text
    traced = torch.jit.load(str(out))
    left, right = torch.full((1, 3, 64, 128), 90.0), torch.full((1, 3, 64, 128), 30.0)
    model = build_model("tiny")
    model.load_state_dict(torch.load(checkpoint, weights_only=True)["state_dict"])
    with torch.no_grad():
        assert float((traced(left, right) - model.eval()(left, right, iters=3)[-1]).abs().max()) <= TOLERANCE_PX


def test_export_bad_input_is_a_one_line_error(tmp_path, checkpoint, capsys):
    with pytest.raises(LearnerError, match="unknown export format"):
        export_model(build_model("tiny"), "tflite", tmp_path / "x", 64, 128)
    assert main(["export", "--model", str(checkpoint), "--format", "onnx", "--out", str(tmp_path / "x.onnx"),
                 "--size", "60x128"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "60x128 (WIDTHxHEIGHT)" in err[0] and "multiples of 8" in err[0]
    with pytest.raises(SystemExit) as exit_:                  # argparse refuses it before anything runs
        main(["export", "--model", str(checkpoint), "--format", "onnx", "--out", str(tmp_path / "x.onnx"),
              "--size", "64"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "WIDTHxHEIGHT" in err[0]
    assert not (tmp_path / "x.onnx").exists()
    assert main(["export", "--model", str(tmp_path / "none.pt"), "--format", "onnx",
                 "--out", str(tmp_path / "x.onnx")]) == 2
