"""Serve a `Coordinator` to other processes over a local socket; `CoordinatorClient` is the
proxy with the same methods, so `Writer` and `Reader` run unchanged in a writer process.

Messages are msgpack (never pickle) over `multiprocessing.connection` (send_bytes /
recv_bytes; the authkey handshake is an HMAC challenge). Request ``[method, args, kwargs]``,
reply ``["ok", result]`` or ``["err", error type name, message]``. One server thread per
connection, so a blocking `lease` or `sample` holds up only its caller; the client opens one
connection per thread.
"""
from __future__ import annotations

import os
import threading
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client, Connection, Listener

import msgpack

from buffer.errors import BufferError
from buffer.remote import METHODS

_ERRORS = {"BufferError": BufferError, "TimeoutError": TimeoutError, "ValueError": ValueError}


class CoordinatorServer:
    """Serves `coordinator` on a fresh AF_UNIX socket until `close()`; `address`, `authkey`."""

    def __init__(self, coordinator, authkey: bytes | None = None) -> None:
        self.coordinator = coordinator
        self.authkey = authkey or os.urandom(16)
        self._listener = Listener(family="AF_UNIX", authkey=self.authkey)
        self.address = self._listener.address
        self._connections: set[Connection] = set()
        self._lock = threading.Lock()                 # guards _connections: each is closed exactly once
        self._closed = False
        self._thread = threading.Thread(target=self._accept, name="buffer-service", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn = self._listener.accept()
            except Exception:  # noqa: BLE001 - closed listener, or a client failing the handshake
                continue
            with self._lock:
                self._connections.add(conn)
            threading.Thread(target=self._serve, args=(conn,), name="buffer-service-conn", daemon=True).start()

    def _serve(self, conn: Connection) -> None:
        try:
            while True:
                method, args, kwargs = msgpack.unpackb(conn.recv_bytes(), raw=False)
                if method not in METHODS:
                    reply = ["err", "BufferError", f"unknown coordinator method {method!r}"]
                else:
                    try:
                        reply = ["ok", getattr(self.coordinator, method)(*args, **kwargs)]
                    except Exception as e:  # noqa: BLE001 - sent back to the caller
                        reply = ["err", type(e).__name__, str(e)]
                conn.send_bytes(msgpack.packb(reply, use_bin_type=True))
        except (EOFError, OSError):
            pass
        finally:
            self._release(conn)

    def _release(self, conn: Connection) -> None:
        """Close `conn` unless the other side (its serving thread, or close()) already did:
        a second close of the same descriptor fails, or closes an unrelated file reusing it."""
        with self._lock:
            if conn not in self._connections:
                return
            self._connections.discard(conn)
            conn.close()

    def close(self) -> None:
        self._closed = True
        self._listener.close()
        with self._lock:
            open_now = list(self._connections)
        for conn in open_now:
            self._release(conn)


class CoordinatorClient:
    """Proxy of a served coordinator: the same methods, plain values in and out."""

    def __init__(self, address: str, authkey: bytes) -> None:
        self.address = address
        self.authkey = authkey
        self._local = threading.local()

    def _call(self, method: str, *args, **kwargs):
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = self._local.conn = Client(self.address, family="AF_UNIX", authkey=self.authkey)
            except AuthenticationError:
                raise BufferError(f"the buffer coordinator at {self.address} refused the authkey") from None
            except OSError as e:
                raise BufferError(f"cannot reach the buffer coordinator at {self.address} ({e}); is the job running?") from None
        try:
            conn.send_bytes(msgpack.packb([method, list(args), kwargs], use_bin_type=True))
            status, *rest = msgpack.unpackb(conn.recv_bytes(), raw=False)
        except (EOFError, OSError) as e:
            self._local.conn = None
            reason = "connection closed" if isinstance(e, EOFError) else (e.strerror or str(e))
            raise BufferError(f"lost the buffer coordinator at {self.address} ({reason})") from None
        if status == "ok":
            return rest[0]
        kind, message = rest
        raise _ERRORS.get(kind, RuntimeError)(message)

    def lease(self, scene: str, timeout: float | None = None) -> list[int] | None:
        return self._call("lease", scene, timeout=timeout)

    def commit(self, slot: int, version: int, summary: dict) -> bool:
        return self._call("commit", slot, version, summary)

    def abort(self, slot: int, version: int) -> bool:
        return self._call("abort", slot, version)

    def sample(self, batch_size: int, timeout: float | None = None) -> list[list[int]]:
        return self._call("sample", batch_size, timeout=timeout)

    def report_reads(self, failed: list[list[int]]) -> None:
        return self._call("report_reads", failed)

    def report_rejected(self, scene: str, count: int, reason: str) -> None:
        return self._call("report_rejected", scene, count, reason)

    def is_current(self, slot: int, version: int) -> bool:
        return self._call("is_current", slot, version)

    def stats(self) -> dict:
        return self._call("stats")

    def index_table(self) -> list[list]:
        return self._call("index_table")

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None
