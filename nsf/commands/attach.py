"""`nsf attach`: add a scene worker to a running job."""
from __future__ import annotations

HELP = "add a scene worker to a running job"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf attach is not built yet")
