"""`nsf train`: train a stereo network on an existing replay buffer."""
from __future__ import annotations

HELP = "train a stereo network on an existing replay buffer"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf train is not built yet")
