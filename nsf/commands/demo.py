"""`nsf demo`: the whole pipeline on built-in procedural scenes (or your captures) with a report."""
from __future__ import annotations

from pathlib import Path

HELP = "the whole pipeline on built-in procedural scenes (or your captures) with a report"


def add_arguments(parser) -> None:
    parser.add_argument("--minutes", type=float, default=None, metavar="M",
                        help="wall-clock minutes of the training stage (default 12; --fast: 0.4)")
    parser.add_argument("--scenes", type=Path, nargs="+", default=None, metavar="PATH",
                        help="your captures (image folders, videos, LLFF folders, ...: anything `nsf scene add` "
                             "takes) instead of the procedural scenes")
    parser.add_argument("--out", type=Path, default=Path("nsf-demo"),
                        help="folder of the report, metrics.json, model.pt and the demo's workspace (default ./nsf-demo)")
    parser.add_argument("--fast", action="store_true",
                        help="smallest sizes and budgets: a smoke run of a couple of minutes")


def run(args) -> int:
    from nsf.demo import demo_config, run_demo
    config = demo_config(fast=args.fast, minutes=args.minutes)
    run_demo(config, args.out, captures=args.scenes)
    return 0
