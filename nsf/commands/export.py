"""`nsf export`: export a checkpoint to ONNX or TorchScript and check it against PyTorch, or its
weights alone (``--format weights``: the small checkpoint `--model` reads, as models are shipped)."""
from __future__ import annotations

from nsf import storage_options
from nsf.modelref import MODEL_HELP, resolve_model
from nsf.ranges import ITERS_MEANING, whole_number
from nsf.sizes import format_size, parse_size

HELP = ("export a checkpoint to ONNX or TorchScript (fixed input size), verified against PyTorch, or its "
        "weights alone (no optimizer state)")
WEIGHTS = "weights"


def add_arguments(parser) -> None:
    from learner.export import FORMATS
    parser.add_argument("--model", required=True, metavar="CKPT", help=MODEL_HELP)
    storage_options.add_argument(parser)
    parser.add_argument("--format", choices=(*FORMATS, WEIGHTS), required=True,
                        help="onnx, torchscript, or weights (the network alone as a .pt checkpoint that "
                             "--model reads; --size and --iters do not apply)")
    parser.add_argument("--out", required=True, help="file to write (.onnx / .pt)")
    parser.add_argument("--size", dest="size_hw", type=parse_size, metavar="WIDTHxHEIGHT", default=(480, 640),
                        help="input size WIDTHxHEIGHT in pixels, both multiples of the model stride; 32 always "
                             "works (default 640x480); pad inputs to it")
    parser.add_argument("--iters", type=whole_number(1, ITERS_MEANING), default=None,
                        help="RAFT-Stereo GRU iterations baked in, >= 1 (default: the preset's test iters)")


def run(args) -> int:
    from nsf.outputs import check_output
    check_output(args.out, "--out")
    from learner.export import TOLERANCE_P99_PX, TOLERANCE_PX, export_model
    from learner.models import load_checkpoint, weights_only
    checkpoint = resolve_model(args.model, args.workspace, storage_options.options(args))
    if args.format == WEIGHTS:
        path = weights_only(checkpoint, args.out)
        print(f"export: {checkpoint} -> {path} (weights only, {path.stat().st_size / 1e6:.1f} MB)")
        return 0
    model, _ = load_checkpoint(checkpoint)
    height, width = args.size_hw
    report = export_model(model, args.format, args.out, height, width, args.iters)
    print(f"export: {checkpoint} -> {report.path} ({report.format}, input {format_size(args.size_hw)}: "
          f"[1,3,{height},{width}] 0..255, "
          f"{report.iters} iters, output disparity [1,1,{height},{width}])")
    print(f"export: max abs difference vs PyTorch on a textured pair: {report.max_abs_diff:.3g} px, 99th "
          f"percentile {report.p99_abs_diff:.3g} px (tolerance {TOLERANCE_PX} / {TOLERANCE_P99_PX} px, "
          f"against bad-1's 1 px)")
    return 0
