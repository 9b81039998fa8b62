"""What a buffer argument accepts (`nsf train --buffer`, `nsf stats PATH`): a store's path or
fsspec URL, or the name of a buffer under WORKSPACE/buffers/ (a job's `buffer` name) -> the store.
"""
from __future__ import annotations

from pathlib import Path

from buffer.errors import BufferError


def resolve_buffer(value: str, workspace: str | Path) -> str:
    """`value` as given when it is a URL or an existing path, else WORKSPACE/buffers/VALUE when
    that exists; BufferError (one line, both places named) when neither does."""
    if "://" in value or Path(value).exists():
        return value
    named = Path(workspace) / "buffers" / value
    if named.exists():
        return str(named)
    raise BufferError(f"buffer {value!r} not found (neither a path nor {named}); pass an existing store "
                      f"or the name of one under {Path(workspace) / 'buffers'}")
