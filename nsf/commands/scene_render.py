"""`nsf scene render`: render a fixed dataset of stereo triplets to files (the paper's offline mode)."""
from __future__ import annotations

HELP = "render a fixed dataset of stereo triplets to files (the paper's offline mode)"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf scene render is not built yet")
