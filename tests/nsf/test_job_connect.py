"""Reaching a Ray cluster that is not there: every `--address` verb answers quickly with one line
saying why (nothing listening, no token on this machine, not a Ray head). A token the cluster
rejects needs a real cluster: tests/nsf/test_job_ray.py covers it."""
from __future__ import annotations

import http.server
import socket
import threading
import time
from pathlib import Path

import pytest

from nsf.cli import main

ROOT = Path(__file__).resolve().parents[2]
ANSWER_SECONDS = 30.0
VERBS = {"run": ["run", str(ROOT / "configs" / "job-tiny.yaml")], "attach": ["attach", "synth:x"],
         "detach": ["detach", "x"], "stats": ["stats", "--json"]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def nsf(args: list[str], workspace: Path) -> tuple[int, float]:
    """`nsf ARGS --workspace WORKSPACE` in this process -> (exit status, seconds it took)."""
    began = time.monotonic()
    code = main([*args, "--workspace", str(workspace)])
    return code, time.monotonic() - began


@pytest.fixture
def env(monkeypatch, tmp_path):
    """No Ray address or token settings, HOME an empty directory; -> monkeypatch to add some."""
    for name in ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    return monkeypatch


def one_error(code: int, capfd) -> str:
    """The one line written (by anything, Ray's C++ core included), an `nsf: error:` with exit 2."""
    out, err = capfd.readouterr()
    lines = [line for line in (out + err).splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("nsf: error: "), (code, lines)
    return lines[0]


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_nothing_listening_is_said_quickly_by_every_verb(verb, env, tmp_path, capfd):
    env.setenv("RAY_AUTH_TOKEN", "not-checked-before-connecting")
    port = free_port()
    code, seconds = nsf([*VERBS[verb], "--address", f"127.0.0.1:{port}"], tmp_path / "ws")
    line = one_error(code, capfd)
    assert f"nothing is listening at 127.0.0.1:{port}" in line and f"ray start --head --port {port}" in line
    assert seconds < ANSWER_SECONDS
    assert not (tmp_path / "ws").exists()          # nsf run did not prepare scenes for a cluster it cannot reach


@pytest.fixture
def grpc_server():
    """A gRPC server with no services on a free port: it answers as a Ray head would, up to the token."""
    from concurrent.futures import ThreadPoolExecutor

    import grpc
    server = grpc.server(ThreadPoolExecutor(max_workers=1))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    yield port
    server.stop(0)


def test_no_token_names_the_places_looked_in(grpc_server, env, tmp_path, capfd):
    code, seconds = nsf(["stats", "--address", f"127.0.0.1:{grpc_server}"], tmp_path / "ws")
    line = one_error(code, capfd)
    assert "no Ray auth token found" in line and "$RAY_AUTH_TOKEN" in line and "$RAY_AUTH_TOKEN_PATH" in line
    assert str(tmp_path / ".ray" / "auth_token") in line and "ray get-auth-token" in line
    assert seconds < ANSWER_SECONDS

    named = tmp_path / "missing-token"
    env.setenv("RAY_AUTH_TOKEN_PATH", str(named))
    code, _ = nsf(["stats", "--address", f"127.0.0.1:{grpc_server}"], tmp_path / "ws")
    assert f"$RAY_AUTH_TOKEN_PATH ({named}: no token there)" in one_error(code, capfd)


@pytest.mark.parametrize("given", [False, True], ids=["no-address", "address"])
def test_nothing_listening_is_not_a_missing_token(given, env, tmp_path, capfd):
    """No token on this machine and no cluster: the line says there is no cluster, not no token."""
    env.setattr("ray._private.utils.read_ray_address", lambda *a, **k: None)   # no cluster recorded here
    port = free_port() if given else None
    code, _ = nsf(["stats", *(["--address", f"127.0.0.1:{port}"] if port else [])], tmp_path / "ws")
    line = one_error(code, capfd)
    assert "token" not in line
    assert (f"nothing is listening at 127.0.0.1:{port}" in line) if port else ("no running job" in line and "nsf run" in line)


class QuietHandler(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args) -> None:   # the requests are not the test's output
        pass


@pytest.fixture
def web_server():
    """An HTTP server on a free port: something that listens but is no Ray head."""
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), QuietHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


@pytest.mark.slow
def test_a_listener_that_is_not_ray_is_said_quickly(web_server, env, tmp_path, capfd):
    env.setenv("RAY_AUTH_TOKEN", "x")
    code, seconds = nsf(["detach", "x", "--address", f"127.0.0.1:{web_server}"], tmp_path / "ws")
    assert f"127.0.0.1:{web_server} accepts connections but is not a Ray cluster" in one_error(code, capfd)
    assert seconds < ANSWER_SECONDS
