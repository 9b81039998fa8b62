"""`nsf predict`: predict disparity for a stereo pair (or folders of pairs)."""
from __future__ import annotations

HELP = "predict disparity for a stereo pair (or folders of pairs)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf predict is not built yet")
