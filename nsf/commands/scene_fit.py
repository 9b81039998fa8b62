"""`nsf scene fit`: fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json."""
from __future__ import annotations

HELP = "fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf scene fit is not built yet")
