"""`nsf synth`: make a procedural scene with exact poses and depth (tests, demo)."""
from __future__ import annotations

HELP = "make a procedural scene with exact poses and depth (tests, demo)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf synth is not built yet")
