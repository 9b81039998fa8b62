"""`nsf train`: train a stereo network on an existing replay buffer.

``nsf train CONFIG --buffer PATH [--run NAME] [--steps N] [--seconds S] [--resume] [--set key=value ...]``
reads a TrainConfig (``configs/train-<name>.yaml`` or a path), samples the buffer (no writer:
whatever it holds is the training set) and writes ``WORKSPACE/runs/NAME/`` (checkpoints,
metrics.csv, TensorBoard). ``nsf train --describe`` prints the parameter count of every model
preset and exits.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from learner.config import TrainConfig
    from learner.train import Learner

HELP = "train a stereo network on an existing replay buffer"


def add_arguments(parser) -> None:
    parser.add_argument("config", nargs="?", help="train preset name (tiny, paper) or YAML path")
    parser.add_argument("--buffer", help="replay buffer: a store path, or a name under WORKSPACE/buffers/")
    parser.add_argument("--run", help="run name under WORKSPACE/runs/ (default: the config's name)")
    parser.add_argument("--steps", type=int, help="total training steps (overrides the config)")
    parser.add_argument("--seconds", type=float, default=None, metavar="S",
                        help="training time budget: stop after S seconds of steps, summed over --resume runs; the "
                             "one-cycle lr spans it (or the steps, whichever ends first)")
    parser.add_argument("--resume", action="store_true", help="continue the run from its newest intact checkpoint")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. --set loss_row=C --set augment.hflip_prob=0")
    parser.add_argument("--describe", action="store_true", help="print the model presets' parameter counts and exit")


def describe_presets() -> list[dict]:
    from learner.models import MODEL_CONFIGS, describe
    return [describe(name) for name in MODEL_CONFIGS]


def _print_presets() -> int:
    from rich.console import Console
    from rich.table import Table
    rows = describe_presets()
    table = Table(title="model presets")
    details = ("n_downsample", "n_gru_layers", "train_iters", "test_iters")
    for column in ("preset", "arch", "params", *details):
        table.add_column(column, justify="left" if column in ("preset", "arch") else "right")
    for row in rows:
        table.add_row(row["model"], str(row.get("arch", "-")), f"{row['params']:,} ({row['params'] / 1e6:.2f}M)",
                      *(str(row.get(key, "-")) for key in details))
    Console(width=120).print(table)
    return 0


def _buffer_path(value: str | None, workspace: Path) -> str:
    from learner.errors import LearnerError
    if not value:
        raise LearnerError("nsf train needs --buffer PATH (a replay buffer written by nsf run or the factory)")
    from nsf.bufferref import resolve_buffer
    return resolve_buffer(value, workspace)


def run(args) -> int:
    if args.describe:
        return _print_presets()
    from learner.config import TrainConfig
    from learner.errors import LearnerError
    from nsf.config import load, resolve_preset
    from nsf.job.run_lock import RunLock

    if not args.config:
        raise LearnerError("nsf train needs a CONFIG (a train preset such as tiny, or a YAML path)")
    if args.seconds is not None and args.seconds <= 0:
        raise LearnerError(f"--seconds {args.seconds:g}: give a positive training time in seconds")
    path = resolve_preset(args.config, "train")
    overrides = list(args.overrides) + ([(f"--steps {args.steps}", f"steps={args.steps}")]
                                        if args.steps is not None else [])
    config = load(TrainConfig, path, overrides)
    url = _buffer_path(args.buffer, args.workspace)
    run_name = args.run or path.stem.removeprefix("train-")
    folder = args.workspace / "runs" / run_name
    with RunLock(folder, "nsf train"):   # one owner per run folder
        figures, learner = _train(config, url, folder, args.resume, args.seconds)
    done = f"loss {figures['loss']:.4f}" if figures else "nothing to do"
    print(f"nsf train: run {run_name} at step {learner.steps_done}/{config.steps} ({done}); "
          f"{learner.skipped} skipped; checkpoints in {learner.checkpoint_dir}")
    return 0


def _train(config: TrainConfig, url: str, folder: Path, resume: bool,
           seconds: float | None) -> tuple[dict | None, Learner]:
    """Train into run folder `folder` on the buffer at `url` (seconds: the time budget) -> (the
    last figures, the Learner)."""
    from learner.errors import LearnerError
    from learner.train import Learner
    from nsf.job.parts import fixed_coordinator, open_learner_source

    coordinator = fixed_coordinator(url, config.batch_size, config.seed)
    ready = coordinator.stats()["ready"]
    if ready < config.batch_size:
        coordinator.close()
        raise LearnerError(f"buffer {url} holds {ready} ready samples, fewer than batch_size "
                           f"{config.batch_size}: fill it first (nsf run) or lower batch_size")
    source = open_learner_source(coordinator.store, coordinator, config.batch_size, prefetch=2)
    try:
        learner = Learner(config, source, folder, resume=resume, budget_seconds=seconds)
        try:
            figures = learner.run(progress=True)
        finally:
            learner.close()
    finally:
        source.close()
        coordinator.close()
    return figures, learner
