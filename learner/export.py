"""Export a stereo model to ONNX or TorchScript for a fixed input size, verified against PyTorch.

The exported graph takes ``left`` and ``right`` float32 [1,3,H,W] images in 0..255 and returns
``disparity`` float32 [1,1,H,W] (positive, full-resolution pixels): the final prediction after a
fixed number of GRU iterations. H and W are fixed at export time (pad inputs to that size).

ONNX uses torch.onnx's TorchScript-based exporter (``dynamo=False``; the dynamo exporter needs
the onnxscript package, which this project does not depend on) at opset 17. The correlation
lookup uses gather + linear interpolation (no grid_sample), so nothing needs a custom op.
Verification runs the exported file (onnxruntime, or torch.jit.load) and PyTorch on one
textured pair (a random texture and the same texture shifted by VERIFY_SHIFT_PX: a pair the
network can match, as the pairs it is used on) and compares the disparities pixel by pixel. The
two are not bit-identical: float32 round-off differs between the runtimes, and the GRU
iterations and the correlation lookup's ``floor`` amplify it, most where nothing matches (on
two independent noise images a network trained longer drifts apart by up to a tenth of a pixel
there, an input no stereo pair resembles). The tolerance is set against the metrics the output is
used for, whose finest threshold is bad-1's 1 px: the largest difference anywhere must stay
within ``TOLERANCE_PX`` (a tenth of bad-1), and the 99th percentile within ``TOLERANCE_P99_PX``
(a hundredth), so an isolated round-off outlier passes but an export off over a whole region
(a wrong op, a mis-traced branch: differences of pixels) is refused. The file is written under
a temporary name beside ``out`` and renamed to ``out`` only once it passes; a refused export is
deleted, never left at ``out``.
"""
from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from learner.errors import LearnerError

FORMATS = ("onnx", "torchscript")
TOLERANCE_PX = 0.1         # largest |exported - PyTorch| anywhere, px: a tenth of bad-1's 1 px
TOLERANCE_P99_PX = 0.01    # 99th percentile of |exported - PyTorch|, px: a hundredth of bad-1's 1 px
VERIFY_SHIFT_PX = 8        # the disparity of the verification pair, px
ONNX_OPSET = 17


@dataclass(frozen=True)
class ExportReport:
    path: Path
    format: str
    height: int
    width: int
    iters: int
    max_abs_diff: float  # pixels, largest |exported file - PyTorch| on the textured pair
    p99_abs_diff: float  # pixels, its 99th percentile over the pixels


class FinalDisparity(nn.Module):
    """(left, right) -> final disparity [B,1,H,W] after ``iters`` updates (the graph that is exported)."""

    def __init__(self, model: nn.Module, iters: int):
        super().__init__()
        self.model = model
        self.iters = iters

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.model(left, right, iters=self.iters, final_only=True)[-1]


def textured_pair(height: int, width: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A stereo pair the network can match: a random texture (noise of `seed` at a quarter of the
    size, upsampled bilinearly) as the left view [1,3,H,W] in 0..255, and the right view the same
    texture VERIFY_SHIFT_PX further left (right x = left x - d), wrapped around."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, max(1, height // 4), max(1, width // 4), generator=g) * 255
    left = nn.functional.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
    return left, torch.roll(left, -VERIFY_SHIFT_PX, dims=3)


def onnx_session(path: Path, threads: int | None = None) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """An exported graph as a function (left, right) -> disparity on ONNX Runtime's CPU provider,
    with ``threads`` intra-op threads (None: torch's current count, which ``--threads`` sets) and
    one inter-op thread (the graph is one chain)."""
    try:
        import onnxruntime
    except ImportError as e:
        raise LearnerError("onnxruntime is not installed: pip install onnxruntime to run ONNX exports") from e
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads or torch.get_num_threads()
    options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def run(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        (out,) = session.run(["disparity"], {"left": left.contiguous().numpy(), "right": right.contiguous().numpy()})
        return torch.from_numpy(out)
    return run


def export_model(model: nn.Module, fmt: str, out: str | Path, height: int, width: int,
                 iters: int | None = None, seed: int = 0) -> ExportReport:
    """Write ``model`` as ``fmt`` to ``out`` for [1,3,height,width] inputs and verify it.

    The model is moved to the CPU in eval mode; ``iters`` (>= 1) defaults to its test iterations.
    Raises LearnerError on a bad format, size or ``iters``, or when the exported file disagrees
    with PyTorch beyond TOLERANCE_PX / TOLERANCE_P99_PX; then nothing is left at ``out``.
    """
    if fmt not in FORMATS:
        raise LearnerError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")
    factor = getattr(model, "factor", 1)
    if height <= 0 or width <= 0 or height % factor or width % factor:
        raise LearnerError(f"export size {width}x{height} (WIDTHxHEIGHT): width and height must be positive "
                           f"multiples of {factor} for this model")
    if iters is not None and iters < 1:
        raise LearnerError(f"iters {iters}: must be >= 1 (GRU iterations baked into the export)")
    iters = int(iters if iters is not None else getattr(model.config, "test_iters", 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")  # renamed to out once verified
    try:
        max_diff, p99_diff = _write_and_compare(model, fmt, partial, height, width, iters, seed)
        if not (max_diff <= TOLERANCE_PX and p99_diff <= TOLERANCE_P99_PX):
            raise LearnerError(f"exported {fmt} model differs from PyTorch by up to {max_diff:.3g} px, "
                               f"99th percentile {p99_diff:.3g} px (tolerance {TOLERANCE_PX} / "
                               f"{TOLERANCE_P99_PX} px): not written to {out}; report the model preset and size")
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return ExportReport(out, fmt, height, width, iters, max_diff, p99_diff)


def _write_and_compare(model: nn.Module, fmt: str, path: Path, height: int, width: int, iters: int,
                       seed: int) -> tuple[float, float]:
    """Write the graph to ``path`` and run it and PyTorch on the textured pair -> (max, 99th percentile)
    of the absolute disparity difference in pixels."""
    graph = FinalDisparity(model.cpu().float().eval(), iters).eval()
    left, right = textured_pair(height, width, seed)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings: shape checks frozen at the export size
        reference = graph(left, right)
        if fmt == "onnx":
            torch.onnx.export(graph, (left, right), str(path), dynamo=False, opset_version=ONNX_OPSET,
                              input_names=["left", "right"], output_names=["disparity"])
            exported = onnx_session(path)(left, right)
        else:
            torch.jit.trace(graph, (left, right), check_trace=False).save(str(path))  # verified below
            exported = torch.jit.load(str(path))(left, right)
    diff = (exported - reference).abs().numpy()
    return float(diff.max()), float(np.percentile(diff, 99))
