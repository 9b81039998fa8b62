"""Output paths checked before a command does its work, so that a path it cannot write is one
line naming the option at the start (not an OS error, or one after a whole evaluation).

`check_output(path, option)` for a file a command writes (eval --json, predict --out, export
--out, stats --plot), ``folder=True`` for a folder it writes into or creates (scene render --out,
demo --out, --workspace). Missing folders above the path are fine (commands create them); an
existing one must be a folder. fsspec URLs (``s3://...``) are left to their filesystem.
"""
from __future__ import annotations

import os
from pathlib import Path

from nsf.errors import OutputError


def check_output(path: str | Path | None, option: str, folder: bool = False) -> None:
    """OutputError unless `path` (None: the option was not given) can be written as a file, or
    as a folder with `folder`: it is not the other kind of thing, no existing path above it is a
    file, and the nearest existing folder above a file can be written to (the file, or the
    temporary file an atomic write renames to it, is created there)."""
    if path is None or "://" in str(path):
        return
    path = Path(path)
    shown = f"{option} {path}"
    if folder and path.exists() and not path.is_dir():
        raise OutputError(f"{shown}: is a file, not a folder; pass a folder path (a missing one is created)")
    if not folder and path.is_dir():
        raise OutputError(f"{shown}: is a folder; pass a file path (a file name inside it, say)")
    above = next(p for p in path.parents if p.exists() or p == p.parent)
    if not above.is_dir():
        raise OutputError(f"{shown}: {above} is a file, not a folder; choose a path under a folder "
                          f"(or move {above} away)")
    if not folder and path.is_file():                  # written in place: the file's permission decides
        if not os.access(path, os.W_OK):
            raise OutputError(f"{shown}: cannot write this file (permission denied); choose another path")
        return
    if not folder and not os.access(above, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot write in {above} (permission denied); choose a folder you can write to")
