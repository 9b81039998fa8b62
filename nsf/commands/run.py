"""`nsf run`: the streaming job: replay buffer + scene workers + learner (--local: one process).

``nsf run CONFIG [--local] [--address ADDR] [--resume] [--set key=value ...]``. CONFIG is a job
YAML (configs/job-*.yaml) or a job preset name (``tiny``). Ends when the learner reaches its
steps, or on Ctrl-C / SIGTERM, with a checkpoint and a consistent buffer (exit 0).
"""
from __future__ import annotations

HELP = "the streaming job: replay buffer + scene workers + learner (--local: one process)"


def add_arguments(parser) -> None:
    parser.add_argument("config", help="job YAML (configs/job-*.yaml) or job preset name (tiny, demo)")
    parser.add_argument("--local", action="store_true", help="run everything in this process, without Ray")
    parser.add_argument("--address", help="Ray cluster address (HOST:PORT, auto, ray://...); default: the "
                                          "config's runtime.address, else $RAY_ADDRESS, else start Ray here")
    parser.add_argument("--resume", action="store_true",
                        help="continue the learner from its newest intact checkpoint, with the existing buffer")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a job key, e.g. --set learner.steps=50 --set buffer.capacity=128")


def run(args) -> int:
    from nsf.config import ConfigError, resolve_preset
    from nsf.job.progress import summary_line
    from nsf.jobconfig import load_job

    overrides = list(args.overrides)
    if args.local and args.address:
        raise ConfigError("--local and --address exclude each other: pick one runtime")
    config = load_job(resolve_preset(args.config, "job"), args.workspace, overrides)
    if args.local:
        config.runtime.mode = "local"
    if args.address:
        config.runtime.mode, config.runtime.address = "ray", args.address
    if config.runtime.mode == "local":
        from nsf.job.local import run_local
        summary = run_local(config, args.workspace, resume=args.resume)
    else:
        from nsf.job.cluster.runtime import run_ray
        summary = run_ray(config, args.workspace, resume=args.resume)
    print(summary_line(summary), flush=True)
    return 0
