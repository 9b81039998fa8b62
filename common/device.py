"""The one device rule: "auto" means the first CUDA device when torch sees one, else the CPU."""
from __future__ import annotations

from common.errors import UserError


def resolve_device(name: str, here: bool = True) -> str:
    """A torch device name from a setting (``auto``, ``cpu``, ``cuda``, ``cuda:N``) -> the device
    name to use ("auto" resolved). UserError for a name torch does not know, and with `here` for a
    CUDA device this machine does not have (where the device is used on another machine, e.g. a
    Ray worker, pass here=False: only the name is checked and "auto" is returned unresolved)."""
    import torch
    if name == "auto":
        if not here:
            return name
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise UserError(f"device {name!r} is not a device: use auto, cpu, cuda or cuda:N") from None
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if here and device.type == "cuda" and (device.index or 0) >= count:
        raise UserError(f"device {name!r}: this machine has {count} CUDA device(s); use auto or cpu")
    return str(device)
