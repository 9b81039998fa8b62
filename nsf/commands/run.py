"""`nsf run`: the streaming job: replay buffer + scene workers + learner (--local: one process)."""
from __future__ import annotations

HELP = "the streaming job: replay buffer + scene workers + learner (--local: one process)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf run is not built yet")
