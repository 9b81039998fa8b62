"""`nsf detach`: remove a scene's workers from a running job."""
from __future__ import annotations

HELP = "remove a scene's workers from a running job"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf detach is not built yet")
