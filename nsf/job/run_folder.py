"""The job's run folder (checkpoints/, metrics.csv, validation.csv, tb/) where the learner writes
it: a local folder, or, with `runtime.storage` set, ``STORAGE/runs/NAME`` on an object store,
which the learner's machine mirrors.

The Learner always writes a local folder. For a run on an object store that folder is a cache of
the learner's machine (CACHE/<digest of the URL>): on resume it is filled first with the run's
newest checkpoint that loads, its CSVs and TensorBoard events; then every new checkpoint, and
the files that changed with it, are uploaded (`sync`: after each checkpoint and at the end), the
checkpoint whole or not at all (common.remote.put_atomic), so a half-written object is never the
run's newest. A checkpoint the learner drops (learner.keep_checkpoints) is deleted there too.
"""
from __future__ import annotations

import hashlib
import shutil
import tempfile
from pathlib import Path

from common.remote import filesystem, is_url, put_atomic
from learner.checkpoint_folder import CHECKPOINT_GLOB, intact_payload, newest_intact_checkpoint
from learner.errors import LearnerError
from learner.train import check_run_folder

CACHE = Path(tempfile.gettempdir()) / "nsf-runs"      # local mirrors of runs on an object store


def _step(path: str | Path | None) -> int:
    """The step of a checkpoint named step_NNNNNNN.pt (-1: none)."""
    return -1 if path is None else int(Path(str(path)).stem[5:])


def newest_fetched(fs, paths: list[str], folder: Path) -> Path | None:
    """Fetch the checkpoints `paths` (oldest step first) of filesystem `fs` into `folder` newest
    first, keeping only the first that loads -> its local path (None: none loads)."""
    for path in reversed(paths):
        target = folder / Path(path).name
        fs.get_file(path, str(target))
        if intact_payload(target) is not None:
            return target
        target.unlink()
    return None


def fetch_checkpoint(url: str, storage_options: dict | None = None) -> Path | None:
    """The checkpoint `url` names on an object store — a .pt object, or the newest one that loads
    of a run folder (its checkpoints/) — fetched into CACHE/models/ -> its local path (None:
    nothing there loads)."""
    fs, path = filesystem(url, storage_options)
    folder = CACHE / "models" / hashlib.sha1(url.encode()).hexdigest()[:16]
    folder.mkdir(parents=True, exist_ok=True)
    if path.endswith(".pt"):
        return newest_fetched(fs, [path] if fs.exists(path) else [], folder)
    base = path.rstrip("/")
    base = base if base.endswith("/checkpoints") else f"{base}/checkpoints"
    return newest_fetched(fs, sorted(fs.glob(f"{base}/{CHECKPOINT_GLOB}")), folder)


class RunFolder:
    """The run at `location` (a local path or an fsspec URL, opened with `storage_options`) as a
    local folder `local` for the Learner, kept in step with the location by `sync`."""

    def __init__(self, location: str, storage_options: dict | None = None) -> None:
        self.location = location
        self.remote = is_url(location)
        self.pushed: dict[str, tuple[int, int]] = {}      # relative path -> (size, mtime_ns) uploaded
        self.synced: str | None = None                    # the newest checkpoint at the last sync_new
        if not self.remote:
            self.local = Path(location)
            return
        self.fs, self.path = filesystem(location, storage_options)
        self.local = CACHE / hashlib.sha1(location.encode()).hexdigest()[:16]

    def remote_checkpoints(self) -> list[str]:
        """The run's checkpoint objects, oldest step first ([] for a local run)."""
        if not self.remote:
            return []
        self.fs.invalidate_cache()                    # another machine may have written since a listing
        return sorted(self.fs.glob(f"{self.path}/checkpoints/{CHECKPOINT_GLOB}"))

    def check_new(self, resume: bool) -> None:
        """LearnerError when the run already holds checkpoints and this is not a resume."""
        if not self.remote:
            check_run_folder(self.local, resume)
        elif not resume and self.remote_checkpoints():
            raise LearnerError(f"{self.location} already holds checkpoints: resume it (--resume) or choose "
                               f"another run name")

    def open(self, resume: bool) -> Path:
        """The local folder the Learner writes, ready: on resume of a run on an object store its
        newest checkpoint and figures pulled, unless this machine's copy holds a newer checkpoint
        that loads (a learner that died before uploading it): then that copy is uploaded and kept;
        a new run there empties the cache."""
        if not self.remote:
            return self.local
        if not resume:
            shutil.rmtree(self.local, ignore_errors=True)
        elif _step(newest_intact_checkpoint(self.local / "checkpoints").path) > _step(
                next(reversed(self.remote_checkpoints()), None)):
            self.sync()
        else:
            self.pull()
        return self.local

    def pull(self) -> Path | None:
        """Fill the local folder afresh with the run's newest checkpoint that loads (older ones and
        damaged ones stay where they are), metrics.csv, validation.csv and tb/ -> the checkpoint's
        local path (None: none loads, or there is none). A local run is left as it is."""
        if not self.remote:
            return None
        shutil.rmtree(self.local, ignore_errors=True)
        (self.local / "checkpoints").mkdir(parents=True)
        found = newest_fetched(self.fs, self.remote_checkpoints(), self.local / "checkpoints")
        for path in self.fs.find(self.path):
            relative = path[len(self.path):].lstrip("/")
            if not relative.startswith("checkpoints/") and not relative.endswith(".partial"):
                (self.local / relative).parent.mkdir(parents=True, exist_ok=True)
                self.fs.get_file(path, str(self.local / relative))
        self.pushed = self._files()
        return found

    def shown(self, local: str | None) -> str | None:
        """How a user reaches the local file `local` of this run: its URL for a run on an object
        store (None stays None)."""
        if local is None or not self.remote:
            return local
        return f"{self.location.rstrip('/')}/{Path(local).relative_to(self.local).as_posix()}"

    def _files(self) -> dict[str, tuple[int, int]]:
        return {str(p.relative_to(self.local)): (p.stat().st_size, p.stat().st_mtime_ns)
                for p in self.local.rglob("*") if p.is_file()}

    def sync_new(self, newest: str | Path | None) -> None:
        """`sync` when the Learner's newest checkpoint is not the one synced last."""
        if self.remote and newest is not None and str(newest) != self.synced:
            self.sync()
            self.synced = str(newest)

    def sync(self) -> int:
        """Upload what changed in the local folder since the last sync, new checkpoints last (so a
        run's newest checkpoint has its figures beside it), and delete the checkpoints the learner
        dropped -> files uploaded (0 for a local run)."""
        if not self.remote:
            return 0
        files = self._files()
        changed = [name for name, stamp in files.items() if self.pushed.get(name) != stamp]
        changed.sort(key=lambda name: name.startswith("checkpoints/"))
        for name in changed:
            put_atomic(self.fs, self.local / name, f"{self.path}/{name}")
        for name in set(self.pushed) - set(files):
            if name.startswith("checkpoints/"):
                self.fs.rm_file(f"{self.path}/{name}")
        self.pushed = files
        return len(changed)
