"""Joining a Ray cluster: `connect`, the one way `nsf run`, `attach`, `detach` and `stats` reach
one, answering within seconds with one line that says what is wrong.

Before ray.init (which retries an unreachable or foreign address for minutes, printing Ray's
warnings) the address is checked here, in this order: "auto" needs a cluster recorded on this
machine, something must accept a TCP connection at HOST:PORT, it must speak gRPC (a Ray head
does), and a token must exist when Ray's token authentication is on (Ray looks in
$RAY_AUTH_TOKEN, the file $RAY_AUTH_TOKEN_PATH names, ~/.ray/auth_token). A token the cluster
rejects is reported as such. Ray's own log lines while joining stay off the terminal.
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
from pathlib import Path

from nsf.errors import JobError

PROBE_SECONDS = 5.0        # TCP connect and gRPC handshake limit, each
CLIENT_PORT = 10001        # the Ray client server's default port (ray://HOST)
TOKEN_FIX = "copy the cluster's token (`ray get-auth-token` on its head) into one of them"


def connect(address: str | None, namespace: str, start: dict | None = None, log_to_driver: bool = False,
            runtime_env: dict | None = None) -> None:
    """Join the Ray cluster at `address` (None: $RAY_ADDRESS, else start one here with the
    `start` arguments of ray.init, else "auto" = the cluster started on this machine) in
    `namespace`; JobError (one line) when it cannot be reached. log_to_driver: show the
    actors' output here (the job's driver does). runtime_env: that of every actor this process
    starts (nsf.job.cluster.actors.code_env; Ray takes local folders only here, per job): a
    connection made without it is made again with it."""
    import ray
    if ray.is_initialized():
        if not runtime_env or ray.get_runtime_context().runtime_env.get("py_modules"):
            return
        ray.shutdown()
    address = address or os.environ.get("RAY_ADDRESS") or None
    kwargs = {"namespace": namespace, "log_to_driver": log_to_driver, **({"runtime_env": runtime_env} if runtime_env else {})}
    if address is None and start is not None:
        ray.init(**kwargs, **start)   # Ray's lines about the instance it starts (dashboard URL) are shown
        return
    kwargs["logging_level"] = logging.ERROR
    address = address or "auto"
    target = _target(address)
    if target is None:
        raise JobError("no running job here: no Ray cluster was started on this machine; start the job with "
                       "`nsf run CONFIG`, or pass --address HOST:PORT of its Ray head")
    _probe(address, *target)   # first: a token matters only where a cluster answers
    _check_token()
    try:
        with _quiet_stderr():   # Ray's core writes its connection warnings straight to file descriptor 2
            ray.init(address=address, **kwargs)
    except ray.exceptions.AuthenticationError:  # a ConnectionError too: test it first
        raise JobError(f"the Ray cluster at {address} rejected the token from {_token_source()}: "
                       f"use the cluster's own token (`ray get-auth-token` on its head)") from None
    except ConnectionError as e:
        raise JobError(f"cannot join a Ray cluster at {address} ({str(e).splitlines()[0]}); start one with "
                       f"`ray start --head` or pass --address HOST:PORT") from None


@contextlib.contextmanager
def _quiet_stderr():
    """File descriptor 2 goes to /dev/null inside the block (what C++ code writes there too)."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _target(address: str) -> tuple[str, int] | None:
    """(host, port) that `address` makes Ray connect to; None for "auto" without a cluster
    recorded on this machine (`ray start` and `nsf run` record theirs)."""
    text = address
    if address == "auto":
        from ray._private.utils import read_ray_address
        text = read_ray_address()
        if not text:
            return None
    default = 6379
    if text.startswith("ray://"):
        text, default = text[len("ray://"):], CLIENT_PORT
    host, _, port = text.rstrip("/").rpartition(":")
    if not host or not port.isdigit():
        host, port = text.rstrip("/"), str(default)
    if not host:
        raise JobError(f"--address {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379), auto or ray://HOST:PORT")
    return host.strip("[]"), int(port)


def _probe(address: str, host: str, port: int) -> None:
    """JobError unless a gRPC server (a Ray head) answers at host:port within PROBE_SECONDS."""
    where = f"{host}:{port}" + ("" if address in (f"{host}:{port}", f"ray://{host}:{port}") else f" (from {address})")
    try:
        socket.create_connection((host, port), timeout=PROBE_SECONDS).close()
    except OSError as e:
        reason = "no answer" if isinstance(e, TimeoutError) else (e.strerror or str(e)).lower()
        raise JobError(f"nothing is listening at {where} ({reason}): start the head there with "
                       f"`ray start --head --port {port}`, or pass the right --address") from None
    import grpc
    channel = grpc.insecure_channel(f"{host}:{port}")
    try:
        grpc.channel_ready_future(channel).result(timeout=PROBE_SECONDS)
    except grpc.FutureTimeoutError:
        raise JobError(f"{where} accepts connections but is not a Ray cluster (no gRPC answer in "
                       f"{PROBE_SECONDS:g} s): pass the address of the Ray head (`ray status` on it shows it)") from None
    finally:
        channel.close()


def _token_paths() -> list[str]:
    named = os.environ.get("RAY_AUTH_TOKEN_PATH")
    return ([named] if named else []) + [str(Path.home() / ".ray" / "auth_token")]


def _check_token() -> None:
    """JobError naming the places looked in when Ray's token authentication is on and none holds a token."""
    from ray._raylet import AuthenticationMode, AuthenticationTokenLoader, get_authentication_mode
    from ray.exceptions import AuthenticationError
    if get_authentication_mode() != AuthenticationMode.TOKEN:
        return
    loader = AuthenticationTokenLoader.instance()
    loader.reset_cache()
    try:
        if loader.has_token(ignore_auth_mode=True):
            return
    except AuthenticationError:   # $RAY_AUTH_TOKEN_PATH names a missing or empty file
        pass
    finally:
        # The loader caches what it read for the whole process: a later connect (or ray.init) of
        # this process must read the token its environment holds then.
        loader.reset_cache()
    named = os.environ.get("RAY_AUTH_TOKEN_PATH")
    looked = ["$RAY_AUTH_TOKEN (unset or empty)",
              f"$RAY_AUTH_TOKEN_PATH ({named}: no token there)" if named else "$RAY_AUTH_TOKEN_PATH (unset)",
              f"{Path.home() / '.ray' / 'auth_token'} (no token there)"]
    raise JobError(f"no Ray auth token found: looked in {', '.join(looked)}; {TOKEN_FIX}, "
                   f"or set RAY_AUTH_MODE=disabled for a cluster started without tokens")


def _token_source() -> str:
    """Where Ray took this process's token from (the first place that holds one)."""
    if os.environ.get("RAY_AUTH_TOKEN", "").strip():
        return "$RAY_AUTH_TOKEN"
    for path in _token_paths():
        if Path(path).is_file() and Path(path).read_text().strip():
            return path
    return "this machine"
