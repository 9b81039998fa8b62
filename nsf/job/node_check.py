"""What a Ray node must share with the driver to run the job's actors: the same Python (major,
minor), Ray, and the major.minor versions of torch, numpy and zarr (a CUDA or CPU build of one
torch version are alike). The driver sends its `versions()` to every actor it starts; an actor
on a node that differs fails at once with one line naming the node and the mismatch.
"""
from __future__ import annotations

import platform
import sys

PACKAGES = ("ray", "torch", "numpy", "zarr")


def _release(version: str, parts: int) -> str:
    """"2.13.0+cu128" -> "2.13" (parts 2)."""
    return ".".join(version.split("+")[0].split(".")[:parts])


def versions() -> dict[str, str]:
    """{"python": "3.11", "ray": "2.61.0", "torch": "2.13", "numpy": "2.3", "zarr": "3.1"}: what must
    match (Ray exactly, the others by major.minor)."""
    import numpy
    import ray
    import torch
    import zarr
    found = {"ray": ray.__version__, "torch": torch.__version__, "numpy": numpy.__version__, "zarr": zarr.__version__}
    return {"python": _release(platform.python_version(), 2),
            **{name: found[name] if name == "ray" else _release(found[name], 2) for name in PACKAGES}}


def mismatch(expected: dict[str, str], here: dict[str, str] | None = None) -> str | None:
    """What of `here` (default: this process's versions()) differs from the driver's `expected`,
    as "torch 2.12 here, 2.13 on the driver"; None when nothing does."""
    here = versions() if here is None else here
    wrong = [f"{name} {here.get(name)} here, {want} on the driver" for name, want in expected.items()
             if here.get(name) != want]
    return "; ".join(wrong) or None


def check_node(expected: dict[str, str], node: str) -> None:
    """JobError (one line, naming `node`) when this process's versions differ from `expected`."""
    from nsf.errors import JobError
    wrong = mismatch(expected)
    if wrong:
        raise JobError(f"node {node} cannot run the job's actors: {wrong} ({sys.executable}); install the "
                       f"driver's versions on it (the same image), or run the driver where they match")
