"""`nsf stats`: replay-buffer statistics, live from a job or from a store on disk."""
from __future__ import annotations

HELP = "replay-buffer statistics, live from a job or from a store on disk"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf stats is not built yet")
