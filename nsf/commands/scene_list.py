"""`nsf scene list`: list the scenes of the workspace with their image counts and NeRF status."""
from __future__ import annotations

HELP = "list the scenes of the workspace with their image counts and NeRF status"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf scene list is not built yet")
