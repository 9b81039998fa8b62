"""Export a stereo model to ONNX or TorchScript for a fixed input size, verified against PyTorch.

The exported graph takes ``left`` and ``right`` float32 [1,3,H,W] images in 0..255 and returns
``disparity`` float32 [1,1,H,W] (positive, full-resolution pixels): the final prediction after a
fixed number of GRU iterations. H and W are fixed at export time (pad inputs to that size).

ONNX uses torch.onnx's TorchScript-based exporter (``dynamo=False``; the dynamo exporter needs
the onnxscript package, which this project does not depend on) at opset 17. The correlation
lookup uses gather + linear interpolation (no grid_sample), so nothing needs a custom op.
Verification runs the exported file (onnxruntime, or torch.jit.load) and PyTorch on one random
pair; the two must agree within ``TOLERANCE_PX`` (float32 round-off accumulated over iterations).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from learner.errors import LearnerError

FORMATS = ("onnx", "torchscript")
TOLERANCE_PX = 1e-3
ONNX_OPSET = 17


@dataclass(frozen=True)
class ExportReport:
    path: Path
    format: str
    height: int
    width: int
    iters: int
    max_abs_diff: float  # pixels, exported file vs PyTorch on a random pair


class FinalDisparity(nn.Module):
    """(left, right) -> final disparity [B,1,H,W] after ``iters`` updates (the graph that is exported)."""

    def __init__(self, model: nn.Module, iters: int):
        super().__init__()
        self.model = model
        self.iters = iters

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.model(left, right, iters=self.iters, final_only=True)[-1]


def _random_pair(height: int, width: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(1, 3, height, width, generator=g) * 255, torch.rand(1, 3, height, width, generator=g) * 255)


def _run_onnx(path: Path, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    try:
        import onnxruntime
    except ImportError as e:
        raise LearnerError("onnxruntime is not installed: pip install onnxruntime to verify ONNX exports") from e
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (out,) = session.run(["disparity"], {"left": left.numpy(), "right": right.numpy()})
    return torch.from_numpy(out)


def export_model(model: nn.Module, fmt: str, out: str | Path, height: int, width: int,
                 iters: int | None = None, seed: int = 0) -> ExportReport:
    """Write ``model`` as ``fmt`` to ``out`` for [1,3,height,width] inputs and verify it.

    The model is moved to the CPU in eval mode; ``iters`` defaults to its test iterations.
    Raises LearnerError on a bad format or size, or when the exported file disagrees with
    PyTorch by more than TOLERANCE_PX.
    """
    if fmt not in FORMATS:
        raise LearnerError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")
    factor = getattr(model, "factor", 1)
    if height <= 0 or width <= 0 or height % factor or width % factor:
        raise LearnerError(f"export size {width}x{height} (WIDTHxHEIGHT): width and height must be positive "
                           f"multiples of {factor} for this model")
    iters = int(iters or getattr(model.config, "test_iters", 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    graph = FinalDisparity(model.cpu().float().eval(), iters).eval()
    left, right = _random_pair(height, width, seed)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings: shape checks frozen at the export size
        reference = graph(left, right)
        if fmt == "onnx":
            torch.onnx.export(graph, (left, right), str(out), dynamo=False, opset_version=ONNX_OPSET,
                              input_names=["left", "right"], output_names=["disparity"])
            exported = _run_onnx(out, left, right)
        else:
            torch.jit.trace(graph, (left, right), check_trace=False).save(str(out))  # verified below
            exported = torch.jit.load(str(out))(left, right)
    diff = float((exported - reference).abs().max())
    if not diff <= TOLERANCE_PX:
        raise LearnerError(f"exported {fmt} model {out} differs from PyTorch by {diff:.3g} px "
                           f"(> {TOLERANCE_PX} px): do not use it; report the model preset and size")
    return ExportReport(out, fmt, height, width, iters, diff)
