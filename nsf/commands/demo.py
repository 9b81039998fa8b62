"""`nsf demo`: the whole pipeline on built-in procedural scenes (or your captures) with a report."""
from __future__ import annotations

from pathlib import Path

HELP = "the whole pipeline on built-in procedural scenes (or your captures) with a report"


def add_arguments(parser) -> None:
    parser.add_argument("--minutes", type=float, default=None, metavar="M",
                        help="wall-clock minutes of the training stage (sets runtime.max_seconds; default: the "
                             "job file's, 12 min; --fast: 0.4)")
    parser.add_argument("--scenes", type=Path, nargs="+", default=None, metavar="PATH",
                        help="your captures (image folders, videos, LLFF folders, ...: anything `nsf scene add` "
                             "takes) instead of the procedural scenes")
    parser.add_argument("--out", type=Path, default=Path("nsf-demo"),
                        help="folder of the report, metrics.json, model.pt and the demo's workspace (default ./nsf-demo)")
    parser.add_argument("--fast", action="store_true",
                        help="smallest sizes and budgets (configs/demo-fast.yaml over the job): a smoke run of a "
                             "couple of minutes")
    parser.add_argument("--config", type=Path, default=None, metavar="JOB_YAML",
                        help="the training job file (default configs/job-demo.yaml: every setting of the demo's "
                             "scenes, NeRFs and training)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a key of the job file, e.g. --set learner.lr=1e-3 --set synth.views=16")


def run(args) -> int:
    from nsf.outputs import check_output
    check_output(args.out, "--out", folder=True)
    from nsf.demo import demo_config, demo_job, run_demo
    job = demo_job(fast=args.fast, minutes=args.minutes, overrides=args.overrides, path=args.config)
    run_demo(demo_config(fast=args.fast), job, args.out, captures=args.scenes)
    return 0
