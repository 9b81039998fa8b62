"""`nsf eval`: evaluate a checkpoint or SGBM on a real stereo set (bad-tau, EPE, D1)."""
from __future__ import annotations

import json
from pathlib import Path

from learner.errors import LearnerError
from nsf.inference_options import add_backend_argument, add_scale_argument, chosen_scale
from nsf import storage_options
from nsf.modelref import MODEL_HELP, resolve_model
from nsf.ranges import ITERS_MEANING, positive_number, whole_number

HELP = "evaluate a checkpoint or SGBM on a real stereo set (bad-tau, EPE, D1)"

# Benchmark thresholds of the paper's protocol (pixels); other kinds use Middlebury's 2 px.
DEFAULT_THRESHOLDS = {"kitti2012": 3.0, "kitti2015": 3.0, "eth3d": 1.0}


def add_arguments(parser) -> None:
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--model", metavar="CKPT", help=MODEL_HELP)
    storage_options.add_argument(parser)
    what.add_argument("--method", choices=["sgbm", "zero"],
                      help="classical baseline instead of a network (zero = disparity 0)")
    what.add_argument("--compare", type=Path, nargs="+", metavar="JSON",
                      help="print earlier --json results side by side instead of evaluating")
    parser.add_argument("--dataset", metavar="KIND:PATH",
                        help="middlebury:DIR, middlebury-legacy:MANIFEST (GT in its declared gt_format and "
                             "gt_scale), kitti2012:DIR, kitti2015:DIR, eth3d:DIR, motorcycle, folder:DIR (16-bit "
                             "PNG GT needs DIR/gt.json {\"gt_scale\": S}), render:DIR (nsf scene render's "
                             "(center, right) pairs, disparity PNGs at index.csv's disparity_scale)")
    parser.add_argument("--res", choices=["F", "H", "Q"], default="H",
                        help="Middlebury split under a MiddEval3 root (default H)")
    parser.add_argument("--iters", type=whole_number(1, ITERS_MEANING), default=None,
                        help="GRU iterations, >= 1 (default: the checkpoint preset's test iterations, 32 for "
                             "raft-stereo)")
    parser.add_argument("--threshold", type=positive_number("bad-tau threshold in pixels"), default=None,
                        help="bad-tau threshold in pixels, > 0 (default 3 KITTI, 1 ETH3D, 2 otherwise)")
    add_scale_argument(parser, "; scored at the GT's size, the scale of each pair in the table and --json")
    parser.add_argument("--limit", type=int, default=None, metavar="N", help="evaluate only the first N pairs")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the result JSON here")
    parser.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")
    add_backend_argument(parser)


def run(args) -> int:
    from nsf.outputs import check_output
    check_output(args.json, "--json")
    from rich.console import Console

    from learner.evaluate import compare_table, evaluate, load_result, make_predictor, result_table

    console = Console()
    if args.compare:
        results = [load_result(p) for p in args.compare]
        console.print(compare_table(results, [p.stem for p in args.compare]))
        return 0
    if not args.dataset:
        raise LearnerError("nsf eval needs --dataset KIND:PATH (e.g. --dataset middlebury:MiddEval3) "
                           "or --compare A.json B.json")
    if args.model is None and args.method is None:
        raise LearnerError("nsf eval needs --model CKPT or --method sgbm|zero")
    from learner.datasets import open_dataset

    model = resolve_model(args.model, args.workspace, storage_options.options(args)) if args.model is not None else None
    if args.limit is not None and args.limit < 1:
        raise LearnerError(f"--limit {args.limit}: give at least 1 pair")
    samples = open_dataset(args.dataset, res=args.res)[:args.limit]
    predict, label = make_predictor(model, args.method, args.iters, args.device, args.backend)
    kind = args.dataset.partition(":")[0]
    threshold = args.threshold if args.threshold is not None else DEFAULT_THRESHOLDS.get(kind, 2.0)
    scale = chosen_scale(args.scale, args.method, model)
    result = evaluate(predict, samples, threshold=threshold, name=args.dataset, method=label, progress=True,
                      scale=scale)
    console.print(result_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        console.print(f"wrote {args.json}")
    return 0
