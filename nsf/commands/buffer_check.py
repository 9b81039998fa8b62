"""`nsf buffer check`: self-test a (shared) store: writer processes and a reader hammer a temporary buffer."""
from __future__ import annotations

HELP = "self-test a (shared) store: writer processes and a reader hammer a temporary buffer"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf buffer check is not built yet")
