"""`nsf scene add`: add a capture (image folder, video, transforms.json, LLFF folder or COLMAP model) as a posed scene."""
from __future__ import annotations

HELP = "add a capture (image folder, video, transforms.json, LLFF folder or COLMAP model) as a posed scene"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf scene add is not built yet")
