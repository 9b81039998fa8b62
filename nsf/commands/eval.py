"""`nsf eval`: evaluate a checkpoint or SGBM on a real stereo set (bad-tau, EPE, D1)."""
from __future__ import annotations

HELP = "evaluate a checkpoint or SGBM on a real stereo set (bad-tau, EPE, D1)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf eval is not built yet")
