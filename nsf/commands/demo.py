"""`nsf demo`: the whole pipeline on built-in procedural scenes (or your captures) with a report."""
from __future__ import annotations

HELP = "the whole pipeline on built-in procedural scenes (or your captures) with a report"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf demo is not built yet")
