"""`nsf export`: export a checkpoint to ONNX or TorchScript and check it against PyTorch."""
from __future__ import annotations

import argparse

HELP = "export a checkpoint to ONNX or TorchScript (fixed input size), verified against PyTorch"


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HEIGHTxWIDTH, e.g. 480x640") from None
    return h, w


def add_arguments(parser) -> None:
    from learner.export import FORMATS
    parser.add_argument("--model", required=True, help="checkpoint (.pt) written by nsf train")
    parser.add_argument("--format", choices=FORMATS, required=True, help="onnx or torchscript")
    parser.add_argument("--out", required=True, help="file to write (.onnx / .pt)")
    parser.add_argument("--size", type=_size, default=(480, 640),
                        help="input size HEIGHTxWIDTH, multiples of the model stride; 32 always works "
                             "(default 480x640); pad inputs to it")
    parser.add_argument("--iters", type=int, default=None,
                        help="RAFT-Stereo GRU iterations baked in (default: the preset's test iters)")


def run(args) -> int:
    from learner.export import TOLERANCE_PX, export_model
    from learner.models import load_checkpoint
    model, _ = load_checkpoint(args.model)
    height, width = args.size
    report = export_model(model, args.format, args.out, height, width, args.iters)
    print(f"export: {args.model} -> {report.path} ({report.format}, input [1,3,{height},{width}] 0..255, "
          f"{report.iters} iters, output disparity [1,1,{height},{width}])")
    print(f"export: max abs difference vs PyTorch on a random pair: {report.max_abs_diff:.3g} px "
          f"(tolerance {TOLERANCE_PX} px)")
    return 0
