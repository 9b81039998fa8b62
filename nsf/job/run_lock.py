"""`RunLock`: one owner per run (WORKSPACE/runs/NAME, or STORAGE/runs/NAME on an object store
with runtime.storage), taken by `nsf run` (both runtimes: the driver holds it) and `nsf train`
before any work that writes, released on exit (errors and Ctrl-C included).

The lock is a lease object, ``RUN/lock.json``: {"host", "pid", "token", "command", "started",
"heartbeat"} (times unix seconds). The protocol needs only what an object store also offers:
- take: create the object only if none exists (a folder: a link of a complete temporary file,
  atomic and failing when the name exists, or an exclusive create where the file system has no
  hard links; an object store: a conditional put, If-None-Match "*", which S3 and S3-compatible
  servers honour), so of two drivers on machines sharing no disk one owns the run;
- hold: the owner renews "heartbeat" every `renew_seconds` (a folder: write a temporary and
  rename it over; an object store: put the object whole), after reading back that the token is
  still its own;
- stale: a holder on this host whose pid is gone (a live one keeps its lock, however old its
  heartbeat), or one on another host whose heartbeat is older than `ttl_seconds`, is taken over: the new record is written over it,
  then read back after `SETTLE_SECONDS`; another token there means a rival took it (refused);
- release: remove the object if it still holds our token.
A second owner is refused with one line naming the holder and the fix (JobError).
"""
from __future__ import annotations

import errno
import json
import os
import secrets
import socket
import threading
import time
from pathlib import Path

from common.remote import filesystem, is_url
from nsf.errors import JobError

LOCK_NAME = "lock.json"
TTL_SECONDS = 60.0        # a lock whose heartbeat is older belongs to no live owner
RENEW_SECONDS = 10.0      # the owner's heartbeat period (well inside the TTL)
SETTLE_SECONDS = 0.5      # wait between a takeover's write and its read-back


def _alive(pid: int) -> bool:
    """Whether process `pid` exists on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # another user's process
        return True
    return True


def _when(seconds: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(seconds))


class _FolderLease:
    """The lock file `LOCK_NAME` of a run folder on this machine's file system."""

    def __init__(self, folder: Path, token: str) -> None:
        self.folder, self.path, self.token = folder, folder / LOCK_NAME, token
        self._created_folder = False

    def open(self) -> None:
        """Make the run folder if it is missing (`close` removes it again while it stays empty)."""
        self._created_folder = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)

    def close(self) -> None:
        """Remove the run folder `open` made when nothing else was written into it."""
        if self._created_folder:
            try:
                self.folder.rmdir()
            except OSError:
                pass

    def read(self) -> str:
        """The lock's text; FileNotFoundError when there is none."""
        return self.path.read_text()

    def _temporary(self, text: str) -> Path:
        tmp = self.folder / f".{LOCK_NAME}.{self.token}.{time.monotonic_ns()}"
        tmp.write_text(text)
        return tmp

    def create(self, text: str) -> bool:
        """Write `text` as the lock unless one exists -> whether it was written."""
        tmp = self._temporary(text)
        try:
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return False
        except OSError as e:                   # a file system without hard links (FUSE mounts, SMB)
            if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS, errno.EXDEV):
                raise
            return self._create_exclusive(tmp)
        finally:
            tmp.unlink(missing_ok=True)

    def _create_exclusive(self, tmp: Path) -> bool:
        """`create` where hard links fail: an exclusive create, then the text written into it
        (a reader meanwhile sees an empty lock, which `acquire` treats as held until it reads)."""
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "wb") as f:
            f.write(tmp.read_bytes())
        return True

    def replace(self, text: str) -> None:
        os.replace(self._temporary(text), self.path)

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)

    def age(self) -> float:
        """Seconds since the lock was last written; FileNotFoundError when there is none."""
        return time.time() - self.path.stat().st_mtime


class _ObjectLease:
    """The lock object `LOCK_NAME` of a run on an object store (fsspec filesystem `fs`); every
    write puts the object whole, so a reader sees one record or another, never a part."""

    def __init__(self, fs, run: str) -> None:
        self.fs, self.path = fs, f"{run.rstrip('/')}/{LOCK_NAME}"

    def open(self) -> None:
        """Nothing to make: an object store has no folders."""

    def close(self) -> None:
        """Nothing to remove."""

    def read(self) -> str:
        return self.fs.cat_file(self.path).decode()

    def create(self, text: str) -> bool:
        try:
            self.fs.pipe_file(self.path, text.encode(), mode="create")
        except FileExistsError:
            return False
        return True

    def replace(self, text: str) -> None:
        self.fs.pipe_file(self.path, text.encode())

    def remove(self) -> None:
        try:
            self.fs.rm_file(self.path)
        except FileNotFoundError:
            pass

    def age(self) -> float:
        self.fs.invalidate_cache(self.path)   # modified() reads a listing cache; the lock changes under it
        modified = self.fs.modified(self.path)
        return time.time() - modified.timestamp()


class RunLock:
    """The lock of the run at `location` (a run folder, or an fsspec URL of one on an object
    store, opened with `storage_options`) for `command` ("nsf run", "nsf train"); a context
    manager (`with RunLock(folder, "nsf run"):`), or acquire() / release()."""

    def __init__(self, location: str | Path, command: str, storage_options: dict | None = None,
                 ttl_seconds: float = TTL_SECONDS, renew_seconds: float = RENEW_SECONDS) -> None:
        self.location = str(location)
        self.command = command
        self.ttl_seconds, self.renew_seconds = ttl_seconds, renew_seconds
        self.token = secrets.token_hex(16)
        self.lease = (_ObjectLease(*filesystem(self.location, storage_options)) if is_url(location)
                      else _FolderLease(Path(location), self.token))
        self.record: dict | None = None
        self._quit = threading.Event()
        self._renewer: threading.Thread | None = None

    def _read(self) -> dict | None:
        """The lock's record; None when there is none, {} when it cannot be read."""
        try:
            record = json.loads(self.lease.read())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return record if isinstance(record, dict) else {}

    def _stale(self, record: dict) -> str | None:
        """Why `record`'s owner is gone, or None while it may live. On this host the process
        decides (a live one stopped by Ctrl-Z, or whose renewals fail on a full disk, keeps its
        lock however old its heartbeat); the heartbeat's age decides for another host's."""
        age = time.time() - float(record.get("heartbeat", 0.0))
        if record.get("host") == socket.gethostname():
            return None if _alive(int(record.get("pid", 0))) else "its process is gone"
        if age > self.ttl_seconds:
            return f"no heartbeat for {age:.0f} s (> {self.ttl_seconds:g} s)"
        return None

    def _holder(self, record: dict) -> str:
        return (f"{record.get('command', 'another command')} on host {record.get('host', '?')}, pid "
                f"{record.get('pid', '?')}, since {_when(float(record.get('started', 0.0)))}")

    # -- taking and giving back ------------------------------------------------------------------
    def acquire(self) -> None:
        """Take the lock, or JobError naming its holder; a stale lock is taken over with one line."""
        self.lease.open()
        now = time.time()
        self.record = {"host": socket.gethostname(), "pid": os.getpid(), "token": self.token,
                       "command": self.command, "started": now, "heartbeat": now}
        text = json.dumps(self.record)
        if not self.lease.create(text):
            held = self._read()
            if held is None:                       # released meanwhile
                if not self.lease.create(text):
                    self._refuse(self._read() or {})
            else:
                why = self._stale(held) if held else self._unreadable()
                if why is None:
                    self._refuse(held)
                self.lease.replace(text)
                time.sleep(SETTLE_SECONDS)
                if (self._read() or {}).get("token") != self.token:
                    self._refuse(self._read() or {})
                print(f"{self.command}: took over the lock of {self.location} from "
                      f"{self._holder(held) if held else 'an unreadable lock file'} ({why})", flush=True)
        self._renewer = threading.Thread(target=self._renew, name="nsf-run-lock", daemon=True)
        self._renewer.start()

    def _unreadable(self) -> str | None:
        """A lock file that cannot be read is stale once it is older than the TTL."""
        try:
            age = self.lease.age()
        except FileNotFoundError:
            return "it was removed"
        return f"unreadable for {age:.0f} s" if age > self.ttl_seconds else None

    def _refuse(self, held: dict) -> None:
        self.lease.close()
        holder = self._holder(held) if held else "a process writing its lock file"
        raise JobError(f"run folder {self.location} is in use by {holder}: wait for it to end or stop it "
                       f"(Ctrl-C, or kill {held.get('pid', 'it')}), or use another run name; a lock of a process "
                       f"that is gone is taken over by itself")

    def _renew(self) -> None:
        while not self._quit.wait(self.renew_seconds):
            try:
                held = self._read()
                if held is None or (held and held.get("token") != self.token):
                    print(f"{self.command}: warning: lost the lock of {self.location} to "
                          f"{self._holder(held or {})}", flush=True)
                    return
                self.record = dict(self.record, heartbeat=time.time())
                self.lease.replace(json.dumps(self.record))
            except OSError:                        # a full or flaky disk: try again next period
                continue

    def release(self) -> None:
        """Stop the heartbeat and remove the lock if it is still ours."""
        self._quit.set()
        if self._renewer is not None:
            self._renewer.join()
        if (self._read() or {}).get("token") == self.token:
            self.lease.remove()
        self.lease.close()

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
