"""`nsf export`: export a checkpoint to ONNX or TorchScript."""
from __future__ import annotations

HELP = "export a checkpoint to ONNX or TorchScript"


def add_arguments(parser) -> None:
    pass


def run(args) -> int:
    raise NotImplementedError("nsf export is not built yet")
