"""The streaming job on a real Ray cluster (one per module: a head node with 2 CPUs plus a second
node with its own custom resource, both on this machine, token authentication on).

Workers render with the exact ray caster of procedural scenes (NeRF fitting is covered by the
local-mode test), so the Ray wiring is what these tests exercise: workers, coordinator and
learner as actors, a scene attached at runtime growing to its balanced share, a worker killed
with SIGKILL restarted by Ray, checksummed batches throughout, live stats and Ray metrics,
workers on both nodes writing to one store, and `ray job submit`.
"""
from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from nsf.cli import main

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "configs" / "job-tiny.yaml"
RAY = Path(sys.executable).with_name("ray")
CAPACITY = 12
# 64x48 procedural scenes rendered exactly into a 12-slot buffer of 64x48 samples; fractional CPUs
# so two workers, an attached third and the learner fit the 2 + 1 CPUs of the cluster.
SMALL = ["synth.width=64", "synth.height=48", "synth.views=6", f"buffer.capacity={CAPACITY}", "buffer.height=48",
         "buffer.width=64", "buffer.min_fill=4", "buffer.samples_per_insert=0", "workers.renderer=exact",
         "workers.num_cpus=0.25", "workers.resources.head=1", "learner.crop=[48,64]", "learner.steps=1000",
         "learner.checkpoint_every=10", "learner.image_every=0", "runtime.learner_num_cpus=0.5",
         "runtime.status_every=2", "runtime.verify_batches=true"]


def sets(items: list[str]) -> list[str]:
    return [arg for item in items for arg in ("--set", item)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(interval)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Head (2 CPUs, resource head, dashboard on 127.0.0.1) + node 2 (1 CPU, resource node2)."""
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)   # what every process of the cluster authenticates with
    temp = tmp_path_factory.mktemp("ray")
    port, dashboard, metrics = free_port(), free_port(), [free_port(), free_port()]
    common = ["--block", "--disable-usage-stats", f"--temp-dir={temp}"]
    nodes = [subprocess.Popen([str(RAY), "start", "--head", f"--port={port}", "--num-cpus=2", '--resources={"head": 100}',
                               "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dashboard}",
                               f"--metrics-export-port={metrics[0]}", *common],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    address = f"127.0.0.1:{port}"
    try:
        import ray
        wait_for(lambda: subprocess.run([str(RAY), "status", f"--address={address}"], capture_output=True).returncode == 0,
                 90, "the head node")
        nodes.append(subprocess.Popen([str(RAY), "start", f"--address={address}", "--num-cpus=1",
                                       '--resources={"node2": 10}', f"--metrics-export-port={metrics[1]}", *common],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        ray.init(address=address, namespace="nsf", log_to_driver=False)
        wait_for(lambda: len([n for n in ray.nodes() if n["Alive"]]) == 2, 90, "the second node")
        yield {"address": address, "dashboard": f"http://127.0.0.1:{dashboard}", "metrics": metrics}
    finally:
        import ray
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


def _stats(cluster) -> dict:
    from nsf.job.cluster import live_stats
    return live_stats(cluster["address"], "nsf")


def _metrics_text(cluster) -> str:
    """Both nodes' Prometheus pages; the metrics endpoint wants the cluster token too."""
    text = ""
    for port in cluster["metrics"]:
        request = urllib.request.Request(f"http://127.0.0.1:{port}/metrics",
                                         headers={"Authorization": f"Bearer {os.environ['RAY_AUTH_TOKEN']}"})
        try:
            text += urllib.request.urlopen(request, timeout=5).read().decode()
        except OSError:
            pass
    return text


def test_streaming_job_attach_kill_restart_stats_two_nodes(cluster, tmp_path, capsys):
    import ray
    ws = tmp_path / "ws"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    driver = subprocess.Popen([sys.executable, "-m", "nsf", "run", str(TINY), "--address", cluster["address"],
                               "--workspace", str(ws), *sets(SMALL)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    try:
        def training():
            assert driver.poll() is None, driver.stdout.read()[-3000:]
            try:
                s = _stats(cluster)
            except Exception:  # noqa: BLE001 - the job's coordinator is not up yet
                return None
            both = {"tiny-room", "tiny-forward"} <= {n for n, v in s["scenes"].items() if v["count"] > 0}
            return s if both and s["learner"].get("steps", 0) >= 2 else None
        stats = wait_for(training, 480, "both scenes in the buffer and learner steps")
        assert stats["workers"]["alive"] == 2 and stats["workers"]["restarts"] == 0

        # a third scene attached at runtime, on the second node, grows to its balanced share
        assert main(["attach", "synth:third:objects", "--address", cluster["address"], "--workspace", str(ws),
                     "--resources", "node2=1"]) == 0
        assert "started third#0" in capsys.readouterr().out

        # SIGKILL a worker process: Ray restarts the actor and it produces again
        victim = stats["workers"]["per_worker"]["tiny-room#0"]
        os.kill(victim["pid"], signal.SIGKILL)

        def restarted():
            w = _stats(cluster)["workers"]["per_worker"]["tiny-room#0"]
            return w if w["restarts"] == 1 and w["pid"] != victim["pid"] and w["rendered"] >= 2 else None
        wait_for(restarted, 300, "the killed worker to be restarted and render again")
        share = wait_for(lambda: _stats(cluster)["scenes"].get("third", {}).get("count", 0) >= CAPACITY // 3,
                         300, "the attached scene's balanced share")
        assert share

        capsys.readouterr()
        assert main(["stats", "--json", "--address", cluster["address"]]) == 0
        stats = json.loads(capsys.readouterr().out)
        assert set(stats["scenes"]) == {"tiny-room", "tiny-forward", "third"}
        assert all(s["count"] > 0 for s in stats["scenes"].values())
        assert stats["workers"]["restarts"] == 1 and stats["workers"]["alive"] == 3
        assert stats["workers"]["per_scene"]["third"]["alive"] == 1
        nodes = {w["scene"]: w["node"] for w in stats["workers"]["per_worker"].values()}
        assert nodes["third"] != nodes["tiny-room"] == nodes["tiny-forward"]     # both nodes, one store
        head = {n["NodeID"] for n in ray.nodes() if n["Resources"].get("head")}
        assert nodes["tiny-room"] in head and nodes["third"] not in head
        lr = stats["learner"]
        assert lr["verified_samples"] >= 2 * lr["steps"] > 0 and lr["torn_samples"] == 0
        assert stats["failed_validation"] == 0 and stats["corrupt_rows"] == 0

        def exported():
            lines = [line for line in _metrics_text(cluster).splitlines() if line.startswith("ray_nsf_")]
            share = any(line.startswith("ray_nsf_scene_share{") and 'scene="third"' in line for line in lines)
            fill = any(line.startswith("ray_nsf_buffer_fill{") for line in lines)
            steps = any(line.startswith("ray_nsf_learner_steps{") and not line.endswith(" 0.0") for line in lines)
            return share and fill and steps
        wait_for(exported, 180, "the job's Ray metrics (fill, the attached scene's share, learner steps)")

        assert main(["detach", "third", "--address", cluster["address"]]) == 0
        after = _stats(cluster)["workers"]["per_worker"]["third#0"]
        assert after["state"] == "exited" and not after["alive"]

        driver.send_signal(signal.SIGTERM)
        out, _ = driver.communicate(timeout=120)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 0, out[-3000:]
    summary = [line for line in out.splitlines() if line.startswith("nsf run: stopped at step")]
    assert summary, out[-3000:]
    step = int(summary[0].split("step ")[1].split("/")[0])
    assert (ws / "runs" / "tiny" / "checkpoints" / f"step_{step:07d}.pt").is_file()
    with pytest.raises(ValueError):
        ray.get_actor("coordinator", namespace="nsf")          # the job's actors are gone
    capsys.readouterr()
    assert main(["stats", str(ws / "buffers" / "tiny"), "--json"]) == 0
    offline = json.loads(capsys.readouterr().out)
    assert offline["ready"] == CAPACITY and set(offline["scenes"]) == {"tiny-room", "tiny-forward", "third"}
    assert offline["writing"] == 0


def test_attach_without_a_running_job_is_a_one_line_error(cluster, tmp_path, capsys):
    assert main(["attach", "synth:x", "--address", cluster["address"], "--workspace", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no running job in Ray namespace 'nsf'" in err


def test_ray_job_submit_runs_the_job(cluster, tmp_path):
    """`ray job submit --working-dir .` of the tiny job; the entrypoint names the project's
    interpreter by its absolute path (the job's shell does not have the venv on PATH)."""
    ws = tmp_path / "ws"
    small = [s for s in SMALL if not s.startswith(("learner.steps", "workers.resources"))]
    entry = [sys.executable, "-m", "nsf", "run", "configs/job-tiny.yaml", "--workspace", str(ws), *sets(small),
             "--set", "learner.steps=6", "--set", "runtime.status_every=1", "--set", "runtime.namespace=submitted"]
    result = subprocess.run([str(RAY), "job", "submit", "--address", cluster["dashboard"], "--working-dir", ".",
                             "--", *entry], capture_output=True, text=True, cwd=ROOT, timeout=400,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-3000:]
    assert "nsf run: finished at step 6/6" in out
    assert any(line.startswith("nsf run: step ") for line in out.splitlines())   # learner steps in the job logs
    assert (ws / "runs" / "tiny" / "checkpoints" / "step_0000006.pt").is_file()


def test_a_wrong_token_is_refused_with_a_one_line_error(cluster):
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32))
    result = subprocess.run([sys.executable, "-m", "nsf", "stats", "--json", "--address", cluster["address"]],
                            capture_output=True, text=True, env=env, timeout=120, cwd=ROOT)
    assert result.returncode == 2
    errors = [line for line in result.stderr.splitlines() if line.startswith("nsf: error:")]
    assert len(errors) == 1 and "token" in errors[0] and "RAY_AUTH_TOKEN" in errors[0], result.stderr[-2000:]
