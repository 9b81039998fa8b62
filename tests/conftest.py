"""Shared fixtures. Tests needing ../shared/data skip when it is absent, fail when NSF_REQUIRE_DATA=1."""
from __future__ import annotations

import contextlib
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("NSF_DATA", ROOT.parent / "shared" / "data"))


def require_data(*parts: str) -> Path:
    """Path under the shared data folder; skip (or fail under NSF_REQUIRE_DATA=1) when missing."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        if os.environ.get("NSF_REQUIRE_DATA") == "1":
            pytest.fail(f"shared data missing: {path} (NSF_REQUIRE_DATA=1)")
        pytest.skip(f"shared data missing: {path}")
    return path


def sets(items: list[str]) -> list[str]:
    """`--set` arguments for each override: ["a=1", "b=2"] -> ["--set", "a=1", "--set", "b=2"]."""
    return [arg for item in items for arg in ("--set", item)]


# configs/job-real.yaml made small for tests: two of its captures (fern, forward-facing; fountain-P11,
# inward), tiny NeRFs of 150 steps without held-out views (enough to render non-flat images, not
# labels that pass the job's photometric gate, so it is off), a 12-slot buffer of 96x64 samples,
# 3 learner steps. Paths relative to the repository root.
REAL = ROOT / "configs" / "job-real.yaml"
# configs/job-tiny.yaml run small: two 64x48 procedural scenes of 6 views, NeRFs fitted for 20
# steps, 64x48 samples, a 16-slot buffer; no augmentation so that 20 steps show the loss falling.
TINY_SMALL = ["synth.width=64", "synth.height=48", "synth.views=6", "nerf.fit.steps=20", "nerf.render.samples=16",
              "nerf.render.background=black", "buffer.capacity=16", "buffer.height=48", "buffer.width=64",
              "buffer.min_fill=4", "workers.triplets.min_ao_fraction=0.0", "learner.crop=[48,64]",
              "learner.steps=20", "learner.checkpoint_every=6", "learner.log_every=1", "learner.image_every=0",
              "learner.augment.enabled=false", "runtime.status_every=2"]

REAL_SMALL = ['scenes=["fern=../shared/data/scenes/fern","fountain-P11=../shared/data/scenes/fountain-P11"]',
              "nerf.preset=tiny", "nerf.fit.steps=150", "nerf.fit.max_seconds=0", "nerf.fit.heldout_every=0",
              "buffer.height=64", "buffer.width=96", "buffer.min_fill=4", "buffer.capacity=12",
              "buffer.samples_per_insert=2", "buffer.spi_error_margin=8", "learner.crop=[64,96]", "learner.steps=3",
              "learner.checkpoint_every=3", "workers.triplets.disparity_range=[1,8]",
              "workers.triplets.max_warp_ratio=0"]


def shifted_pair(root: Path) -> Path:
    """A folder:DIR dataset at `root` of one 64x32 textured pair whose right view is the left
    shifted by 2 px, with its ground truth (disparity 2 everywhere) -> root."""
    import cv2
    import numpy as np

    from common.pfm import write_pfm
    left = np.random.default_rng(0).integers(0, 255, (32, 68, 3), dtype=np.uint8)
    for sub in ("left", "right", "gt"):
        (root / sub).mkdir(parents=True)
    cv2.imwrite(str(root / "left" / "a.png"), left[:, 4:])
    cv2.imwrite(str(root / "right" / "a.png"), left[:, 2:-2])
    write_pfm(root / "gt" / "a.pfm", np.full((32, 64), 2.0, np.float32))
    return root


@pytest.fixture
def shared_data() -> Path:
    return require_data()


@pytest.fixture(autouse=True, scope="session")
def _threads():
    import torch
    # One thread unless NSF_TORCH_THREADS says otherwise: on shared cores two torch threads ran a
    # step many times slower than one (benchmarks/README.md, Threads), and CI machines are shared.
    threads = int(os.environ.get("NSF_TORCH_THREADS", 1))
    torch.set_num_threads(threads)
    # The CLI verbs called in-process (nsf/threads.py) and the tests' subprocesses default to it too.
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    yield


@pytest.fixture(params=["memory", "local"])
def url(request, tmp_path) -> str:
    """A buffer location: zarr's in-process memory:// store, then a local folder (same suite)."""
    if request.param == "memory":
        return f"memory://nsf-{tmp_path.name}/buf"
    return str(tmp_path / "buf")


class FakeClock:
    """A coordinator clock (`buffer.clock.Clock`) whose time moves only by `advance` or by a
    wait, which returns at once having advanced by its timeout: leases expire and timeouts run
    out without sleeping. For a test driving the coordinator from its own thread: a wait
    without a timeout would never end, so it raises."""

    def __init__(self, start: float = 1_000_000.0) -> None:
        self.time = start

    def now(self) -> float:
        return self.time

    def advance(self, seconds: float) -> None:
        self.time += seconds

    def wait(self, cond, seconds: float | None) -> None:
        if seconds is None:
            raise RuntimeError("a wait without a timeout on a FakeClock never ends: nothing else moves its time")
        self.time += seconds


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


FITTED_ROOM_TIMEOUT = 2400   # seconds: the first test using fitted_room also pays its fit (minutes on a busy machine)


def pytest_collection_modifyitems(config, items):  # noqa: ARG001 - pytest hook signature
    """Tests using the session's fitted_room get a timeout that covers fitting it, whichever of
    them runs first (pytest-timeout counts fixture setup in the test's time), and are slow.

    Under pytest-xdist with ``--dist loadgroup`` (`make test`, `make test-fast`), the tests of
    fitted_room run in one worker process, one after another: a session fixture is per worker,
    so one group fits it once. (`make test` runs the Ray tests in a process of their own.)"""
    for item in items:
        uses_room = "fitted_room" in getattr(item, "fixturenames", ())
        if uses_room and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(FITTED_ROOM_TIMEOUT))
        if uses_room:               # its fit takes minutes: slow, whichever test pays for it
            item.add_marker(pytest.mark.xdist_group("fitted_room"))
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def fitted_room(tmp_path_factory):
    """A dense handheld arc of a procedural room (24 views of 64x48) and its `tiny` NeRF with a
    1800-step budget (the preset's 600 steps reach 25 dB, but the disparity test needs
    sub-percent depth), fitted once per session (the slow part of the NeRF and triplet tests)
    -> (Scene, fit report)."""
    from factory.nerf import NerfConfig, fit_scene
    from factory.scenes.synth import make_scene
    from nsf.config import load, resolve_preset
    root = tmp_path_factory.mktemp("nerf") / "scenes" / "room"
    scene = make_scene(root, "room", layout="room", n_views=24, width=64, height=48, seed=1, texture_size=64)
    return scene, fit_scene(root, load(NerfConfig, resolve_preset("tiny", "nerf"), ["fit.steps=1800"]), progress=False)


@pytest.fixture
def s3(monkeypatch, request) -> tuple[str, dict]:
    """(s3://BUCKET of a new empty bucket, storage options) on a local S3 server, stopped at the
    end (the server's buckets live in this process: each test makes its own)."""
    import logging
    import uuid

    import s3fs
    from moto.server import ThreadedMotoServer
    for name in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "AWS_PROFILE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")  # closed: only explicit options reach the server
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")  # never ask a metadata service for credentials
    monkeypatch.setenv("AWS_CONFIG_FILE", str(request.path.parent / "no-aws-config"))
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(request.path.parent / "no-aws-credentials"))
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # the server's request log
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    request.addfinalizer(server.stop)
    host, port = server.get_host_and_port()
    options = {"endpoint_url": f"http://{host}:{port}", "key": "nsf", "secret": "nsf-secret"}
    bucket = f"nsf-{uuid.uuid4().hex[:12]}"
    s3fs.S3FileSystem(**options, skip_instance_cache=True).mkdir(bucket)
    return f"s3://{bucket}", options


# -- Ray clusters of tests (tests/nsf/test_job_ray.py, tests/test_cluster_no_shared_disk.py) ---------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5, progress=None, stall: float = 300.0):
    """predicate()'s first true value. Without `progress`: fail after `timeout` s. With it (a
    function returning anything comparable): fail when its value stays the same for `stall` s,
    or after `timeout` s in all."""
    began = last_change = time.monotonic()
    last = progress() if progress else None
    while True:
        value = predicate()
        if value:
            return value
        now = time.monotonic()
        if progress:
            current = progress()
            if current != last:
                last, last_change = current, now
            assert now - last_change < stall, f"no progress for {stall} s while waiting for {what} (at {last})"
        assert now - began < timeout, f"timed out after {timeout} s waiting for {what}"
        time.sleep(interval)


def ray_agents() -> list[str]:
    """`ray start` flags putting a node's agents on free ports, not Ray's fixed defaults: another
    Ray on this machine (a second test run, a soak) may hold those."""
    return [f"--dashboard-agent-listen-port={free_port()}", f"--dashboard-agent-grpc-port={free_port()}",
            f"--runtime-env-agent-port={free_port()}"]


def ray_connect(ray, address: str) -> bool:
    """ray.init to the cluster at `address`; False while its head's raylet is not registered yet
    (`ray status` answers once the GCS is up, which on a loaded machine can be seconds earlier:
    ray.init then finds "no node info" for this machine)."""
    try:
        ray.init(address=address, namespace="nsf", log_to_driver=False)
        return True
    except (RuntimeError, ConnectionError):
        ray.shutdown()
        return False


# One token for every cluster of a test process: Ray's core reads it once per process, so a
# second cluster with a token of its own could never be joined after the first.
RAY_TOKEN = secrets.token_hex(32)


@contextlib.contextmanager
def two_node_cluster(temp: Path, head: list[str], second: list[str], wrap=lambda argv: argv):
    """A Ray head started with `ray start --head` + `head` flags, then a second node joining it
    with `second` flags (its argv passed through `wrap`, e.g. into another mount namespace), both
    with the cluster token RAY_TOKEN and --block; this process joined to it -> the head's address.
    Ray left and both nodes stopped at the end, also on failure. The head's temporary folder is
    `temp`, the second's `temp/n2`: as on machines of their own, for nodes sharing one, each node's
    runtime-env agent unpacks a job's working_dir into the same folder, deleting and unpacking it
    again (Ray unpacks with overwrite) under a driver already running from it."""
    import ray
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = RAY_TOKEN               # what every process of the cluster authenticates with
    ray_bin = str(Path(sys.executable).with_name("ray"))
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = ["--block", "--disable-usage-stats"]
    nodes = [subprocess.Popen([ray_bin, "start", "--head", f"--port={port}", *head, f"--temp-dir={temp}", *common,
                               *ray_agents()],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        wait_for(lambda: subprocess.run([ray_bin, "status", f"--address={address}"], capture_output=True).returncode == 0,
                 300, "the head node")
        nodes.append(subprocess.Popen(wrap([ray_bin, "start", f"--address={address}", *second,
                                            f"--temp-dir={temp / 'n2'}", *common, *ray_agents()]),
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=temp))
        wait_for(lambda: ray_connect(ray, address), 300, "the head's raylet (ray.init)")
        wait_for(lambda: len([n for n in ray.nodes() if n["Alive"]]) == 2, 300, "the second node")
        yield address
    finally:
        ray.shutdown()
        for node in reversed(nodes):
            node.terminate()
        for node in nodes:
            try:
                node.wait(timeout=60)
            except subprocess.TimeoutExpired:
                node.kill()
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved


@pytest.fixture
def namespace():
    """A fresh Ray namespace for the test's job; its named actors (hub, workers) are killed
    afterwards, also when the test failed with the job still running (request it after the
    cluster's fixture: this process is joined to the cluster then)."""
    import ray
    name = f"test-{secrets.token_hex(4)}"
    yield name
    for actor in ray.util.list_named_actors(all_namespaces=True):
        if actor["namespace"] == name:
            try:
                ray.kill(ray.get_actor(actor["name"], namespace=name))
            except ValueError:
                pass


@pytest.fixture
def drivers():
    """Popen objects of `nsf run` drivers: stopped (SIGTERM, then SIGKILL) at the end of the test."""
    started: list[subprocess.Popen] = []
    yield started
    for driver in started:
        if driver.poll() is None:
            driver.send_signal(signal.SIGTERM)
            try:
                driver.wait(timeout=120)
            except subprocess.TimeoutExpired:
                driver.kill()
                driver.wait()


@pytest.fixture
def remote_caches():
    """The machine's caches of stored scenes and runs (nsf.job.shared_scenes / run_folder): what
    a test adds to them is removed after it, also when it fails (what others add stays)."""
    import shutil

    from nsf.job.run_folder import CACHE as RUNS
    from nsf.job.shared_scenes import CACHE as SCENES

    def entries() -> set[Path]:
        return {p for folder in (RUNS, SCENES, RUNS / "models") if folder.is_dir() for p in folder.iterdir()}
    before = entries()
    yield
    for path in entries() - before:
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
