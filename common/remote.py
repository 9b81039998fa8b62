"""fsspec URLs (``s3://bucket/key``, ``gs://...``, ``memory://...``) beside local paths: which a
location is, its filesystem, and writing an object so that readers never see it half-written.
"""
from __future__ import annotations

from pathlib import Path


def is_url(location: str | Path) -> bool:
    """True for an fsspec URL other than file:// (a location no other machine reaches by path)."""
    text = str(location)
    return "://" in text and not text.startswith("file://")


def filesystem(url: str, storage_options: dict | None = None):
    """(fsspec filesystem, path within it) of `url`, opened with `storage_options` (for s3:// the
    keyword arguments of s3fs.S3FileSystem: endpoint_url, key, secret...)."""
    import fsspec
    return fsspec.core.url_to_fs(url, **(storage_options or {}))


def put_atomic(fs, local: str | Path, path: str) -> None:
    """Upload the file `local` to `path` so that `path` appears whole or not at all: written under
    a temporary name beside it, then moved (on S3 a server-side copy, atomic at the destination)."""
    partial = f"{path}.partial"
    fs.put_file(str(local), partial)
    fs.mv(partial, path)
