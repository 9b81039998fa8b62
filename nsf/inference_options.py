"""The inference options of `nsf eval` and `nsf predict`: ``--scale auto|S`` (the rule:
learner.autoscale) and ``--backend torch|onnx`` (learner.onnx_backend)."""
from __future__ import annotations

import argparse

from learner.autoscale import AUTO, AutoScale, auto_scale_for

SCALE_HELP = ("input scale: auto (default) shows a network each pair shrunk until its largest disparities, "
              "estimated by a coarse SGBM pass, are at most the network's (in proportion to the "
              "disparities it was trained on: 58.8 px for ns-tiny; learner/autoscale.py), SGBM "
              "each pair at full size, and prints the scale per pair; a factor S forces one (0.5 = half size). "
              "The prediction is resized back, its values times full / reduced width")


def scale_value(text: str) -> float | str:
    """argparse type: ``auto`` or a positive factor."""
    if text.strip().lower() == AUTO:
        return AUTO
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: give auto or a positive factor (0.5 = half size)")
    return value


def chosen_scale(scale: float | str, method: str | None, model) -> float | AutoScale:
    """What --scale asks for: a factor as given; auto -> the rule of the --method, or of the
    --model checkpoint (learner.autoscale.auto_scale_for, its target from the checkpoint's info)."""
    if scale != AUTO:
        return scale
    from learner.models import checkpoint_info  # torch: only once a command runs
    return auto_scale_for(method, checkpoint_info(model) if model is not None else None)


def add_scale_argument(parser, extra_help: str = "") -> None:
    parser.add_argument("--scale", type=scale_value, default=AUTO, metavar="auto|S", help=SCALE_HELP + extra_help)


def add_backend_argument(parser) -> None:
    from learner.evaluate import BACKENDS  # torch: parsers are built only for the verb being run
    parser.add_argument("--backend", choices=BACKENDS, default="torch",
                        help="run a --model in PyTorch (default) or as an ONNX graph on ONNX Runtime (CPU only; "
                             "exported once per checkpoint and --iters into ~/.cache/nsf/onnx, faster on one "
                             "thread)")
