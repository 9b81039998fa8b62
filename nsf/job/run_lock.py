"""`RunLock`: one owner per run folder (WORKSPACE/runs/NAME), taken by `nsf run` (both runtimes:
the driver holds it) and `nsf train` before any work that writes, released on exit (errors and
Ctrl-C included).

The lock is a lease object, ``RUN/lock.json``: {"host", "pid", "token", "command", "started",
"heartbeat"} (times unix seconds). The protocol needs only what an object store also offers:
- take: create the object only if none exists (a link of a complete temporary file, atomic
  and failing when the name exists; an exclusive create where the file system has no hard
  links; an object store would need a conditional put: run folders are local paths today);
- hold: the owner renews "heartbeat" every `renew_seconds` (write a temporary, rename it over),
  after reading back that the token is still its own;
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


class RunLock:
    """The lock of run folder `folder` for `command` ("nsf run", "nsf train"); a context manager
    (`with RunLock(folder, "nsf run"):`), or acquire() / release()."""

    def __init__(self, folder: str | Path, command: str, ttl_seconds: float = TTL_SECONDS,
                 renew_seconds: float = RENEW_SECONDS) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command
        self.ttl_seconds, self.renew_seconds = ttl_seconds, renew_seconds
        self.token = secrets.token_hex(16)
        self.record: dict | None = None
        self._created_folder = False
        self._quit = threading.Event()
        self._renewer: threading.Thread | None = None

    # -- the lease object ---------------------------------------------------------------------
    def _read(self) -> dict | None:
        """The lock's record; None when there is none, {} when it cannot be read."""
        try:
            record = json.loads(self.path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return record if isinstance(record, dict) else {}

    def _temporary(self, record: dict) -> Path:
        tmp = self.folder / f".{LOCK_NAME}.{self.token}.{time.monotonic_ns()}"
        tmp.write_text(json.dumps(record))
        return tmp

    def _create(self, record: dict) -> bool:
        """Write `record` as the lock unless one exists -> whether it was written."""
        tmp = self._temporary(record)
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
        """`_create` where hard links fail: an exclusive create, then the record written into it
        (a reader meanwhile sees an empty lock, which `acquire` treats as held until it reads)."""
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "wb") as f:
            f.write(tmp.read_bytes())
        return True

    def _replace(self, record: dict) -> None:
        os.replace(self._temporary(record), self.path)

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
        self._created_folder = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)
        now = time.time()
        self.record = {"host": socket.gethostname(), "pid": os.getpid(), "token": self.token,
                       "command": self.command, "started": now, "heartbeat": now}
        if not self._create(self.record):
            held = self._read()
            if held is None:                       # released meanwhile
                if not self._create(self.record):
                    self._refuse(self._read() or {})
            else:
                why = self._stale(held) if held else self._unreadable()
                if why is None:
                    self._refuse(held)
                self._replace(self.record)
                time.sleep(SETTLE_SECONDS)
                if (self._read() or {}).get("token") != self.token:
                    self._refuse(self._read() or {})
                print(f"{self.command}: took over the lock of {self.folder} from "
                      f"{self._holder(held) if held else 'an unreadable lock file'} ({why})", flush=True)
        self._renewer = threading.Thread(target=self._renew, name="nsf-run-lock", daemon=True)
        self._renewer.start()

    def _unreadable(self) -> str | None:
        """A lock file that cannot be read is stale once it is older than the TTL."""
        try:
            age = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return "it was removed"
        return f"unreadable for {age:.0f} s" if age > self.ttl_seconds else None

    def _refuse(self, held: dict) -> None:
        self._undo_folder()
        holder = self._holder(held) if held else "a process writing its lock file"
        raise JobError(f"run folder {self.folder} is in use by {holder}: wait for it to end or stop it "
                       f"(Ctrl-C, or kill {held.get('pid', 'it')}), or use another run name; a lock of a process "
                       f"that is gone is taken over by itself")

    def _renew(self) -> None:
        while not self._quit.wait(self.renew_seconds):
            try:
                held = self._read()
                if held is None or (held and held.get("token") != self.token):
                    print(f"{self.command}: warning: lost the lock of {self.folder} to "
                          f"{self._holder(held or {})}", flush=True)
                    return
                self.record = dict(self.record, heartbeat=time.time())
                self._replace(self.record)
            except OSError:                        # a full or flaky disk: try again next period
                continue

    def release(self) -> None:
        """Stop the heartbeat and remove the lock if it is still ours."""
        self._quit.set()
        if self._renewer is not None:
            self._renewer.join()
        if (self._read() or {}).get("token") == self.token:
            self.path.unlink(missing_ok=True)
        self._undo_folder()

    def _undo_folder(self) -> None:
        """Remove the run folder this lock made when nothing else was written into it."""
        if self._created_folder:
            try:
                self.folder.rmdir()
            except OSError:
                pass

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
