"""Scenes for workers on machines that do not have them: with `runtime.storage` set, a fitted
scene is stored once under ``STORAGE/scenes/NAME/DIGEST/`` (the files its renderer reads:
factory.triplets.worker.renderer_files; DIGEST the first 16 hex digits of their sha1, so a refit
scene gets a new folder and workers of the old one keep theirs), and a worker anywhere fetches
it into a cache folder of its machine before rendering.

A stored scene is complete once its ``done`` object exists (written last); a scene cut off
while uploading is uploaded again. A fetched copy is renamed into place whole, so two workers
of one machine never read each other's half-copied files.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from common.remote import filesystem, put_atomic
from factory.triplets.worker import renderer_files

CACHE = Path(tempfile.gettempdir()) / "nsf-scenes"    # fetched scenes, per machine


def scene_digest(root: Path, renderer: str) -> str:
    """First 16 hex digits of the sha1 of the renderer's files of the scene at `root`."""
    sha = hashlib.sha1()
    for name in renderer_files(renderer):
        sha.update(name.encode() + b"\0" + (root / name).read_bytes())
    return sha.hexdigest()[:16]


def share_scene(root: Path, name: str, storage: str, storage_options: dict | None, renderer: str) -> tuple[str, int]:
    """Store the scene at `root` (its renderer's files) under STORAGE/scenes/NAME/DIGEST unless it
    is there -> (its URL, bytes uploaded now: 0 when it was stored before)."""
    url = f"{storage.rstrip('/')}/scenes/{name}/{scene_digest(root, renderer)}"
    fs, path = filesystem(url, storage_options)
    if fs.exists(f"{path}/done"):
        return url, 0
    sent = 0
    for file in renderer_files(renderer):
        put_atomic(fs, root / file, f"{path}/{file}")
        sent += (root / file).stat().st_size
    fs.pipe_file(f"{path}/done", json.dumps({"files": list(renderer_files(renderer)), "bytes": sent}).encode())
    return url, sent


def fetch_scene(url: str, storage_options: dict | None, renderer: str) -> tuple[Path, int]:
    """The stored scene at `url` as a folder of this machine (fetched into CACHE unless it was)
    -> (the folder, bytes fetched now: 0 when it was cached). FileNotFoundError naming the URL
    when it is not a complete stored scene."""
    name, digest = url.rstrip("/").split("/")[-2:]
    local = CACHE / f"{name}-{digest}"
    if local.is_dir():
        return local, 0
    fs, path = filesystem(url, storage_options)
    if not fs.exists(f"{path}/done"):
        raise FileNotFoundError(f"{url}: no stored scene there (no done object); the driver stores it on start")
    CACHE.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=CACHE))
    got = 0
    try:
        for file in renderer_files(renderer):
            (partial / file).parent.mkdir(parents=True, exist_ok=True)
            fs.get_file(f"{path}/{file}", str(partial / file))
            got += (partial / file).stat().st_size
        os.rename(partial, local)
    except OSError:
        if not local.is_dir():               # not another worker's copy that won the rename
            raise
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return local, got


def scene_locations(config, roots: dict[str, Path]) -> dict[str, str]:
    """Where the job's workers read each scene of `roots` ({name: folder here}): the folder itself
    without runtime.storage (a disk every node sees), else the scene stored there (share_scene;
    one line per scene says where, and the bytes sent) -> {name: path or URL}."""
    storage = config.runtime.storage
    if not storage:
        return {name: str(root) for name, root in roots.items()}
    out = {}
    for name, root in roots.items():
        out[name], sent = share_scene(root, name, storage, config.buffer.storage_options or None,
                                      config.workers.renderer)
        print(f"nsf: scene {name!r} for the workers: {out[name]} "
              f"({f'{sent:,} bytes stored now' if sent else 'stored before'})", flush=True)
    return out
