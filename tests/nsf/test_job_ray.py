"""The streaming job on a real Ray cluster (one per module: a head node with 2 CPUs plus a second
node with its own custom resource, both on this machine, token authentication on).

Workers render with the exact ray caster of procedural scenes (NeRF fitting is covered by the
local-mode test), so the Ray wiring is what these tests exercise: workers, coordinator and
learner as actors, a scene attached at runtime growing to its balanced share, a worker killed
with SIGKILL restarted by Ray, checksummed batches throughout, live stats and Ray metrics,
workers on both nodes writing to one store, a worker Ray cannot place reported as pending, and
`ray job submit`. Each test runs its job in a namespace of its own, and finalizers stop its driver
and remove the namespace's actors even when the test fails; waits last as long as the job makes
progress (learner steps, inserts, rendered triplets, driver output), so a busy machine only slows
them down.
"""
from __future__ import annotations

import json
import os
import re
import secrets
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from conftest import REAL, REAL_SMALL, free_port, require_data, sets, two_node_cluster, wait_for
from nsf.cli import main

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"
RAY = Path(sys.executable).with_name("ray")
CAPACITY = 12
# 64x48 procedural scenes rendered exactly into a 12-slot buffer of 64x48 samples; fractional CPUs
# so two workers, an attached third and the learner fit the 2 + 1 CPUs of the cluster.
SMALL = ["synth.width=64", "synth.height=48", "synth.views=6", f"buffer.capacity={CAPACITY}", "buffer.height=48",
         "buffer.width=64", "buffer.min_fill=4", "buffer.samples_per_insert=0", "workers.renderer=exact",
         "workers.num_cpus=0.25", "workers.resources.head=1", "learner.crop=[48,64]", "learner.steps=1000",
         "learner.checkpoint_every=10", "learner.image_every=0", "runtime.learner_num_cpus=0.5",
         "runtime.status_every=2"]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Head (2 CPUs, resource head, dashboard on 127.0.0.1) + node 2 (1 CPU, resource node2)."""
    temp = tmp_path_factory.mktemp("ray")
    dashboard, metrics = free_port(), [free_port(), free_port()]
    head = ["--num-cpus=2", '--resources={"head": 100}', "--include-dashboard=true", "--dashboard-host=127.0.0.1",
            f"--dashboard-port={dashboard}", f"--metrics-export-port={metrics[0]}",
            f"--ray-client-server-port={free_port()}"]
    second = ["--num-cpus=1", '--resources={"node2": 10}', f"--metrics-export-port={metrics[1]}"]
    with two_node_cluster(temp, head, second) as address:
        yield {"address": address, "dashboard": f"http://127.0.0.1:{dashboard}", "metrics": metrics}


def _stats(cluster, namespace: str) -> dict:
    from nsf.job.cluster.attach import live_stats
    return live_stats(cluster["address"], namespace)


def _progress(cluster, namespace: str, log: Path):
    """What grows while the job gets anywhere: learner steps, inserts and rendered triplets once
    its coordinator is up, the driver's output (scene preparation) before."""
    try:
        s = _stats(cluster, namespace)
    except Exception:  # noqa: BLE001 - the job's coordinator is not up yet
        return log.stat().st_size
    return (s["learner"].get("steps", 0), s["inserts"], sum(w.get("rendered", 0) for w in s["workers"]["per_worker"].values()))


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


@pytest.mark.timeout(3600)   # its waits end as soon as the job gets there; a loaded machine needs long
def test_streaming_job_attach_kill_restart_stats_two_nodes(cluster, namespace, drivers, tmp_path, capsys, monkeypatch):
    import ray
    ws, log = tmp_path / "ws", tmp_path / "driver.log"
    address = ["--address", cluster["address"], "--namespace", namespace]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    with log.open("w") as out:
        driver = subprocess.Popen([sys.executable, "-m", "nsf", "run", str(TINY), "--address", cluster["address"],
                                   "--workspace", str(ws), *sets(SMALL), "--set", f"runtime.namespace={namespace}"],
                                  stdout=out, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    drivers.append(driver)
    progress = lambda: _progress(cluster, namespace, log)  # noqa: E731
    stats_now = lambda: _stats(cluster, namespace)  # noqa: E731

    def training():
        assert driver.poll() is None, log.read_text()[-3000:]
        try:
            s = stats_now()
        except Exception:  # noqa: BLE001 - the job's coordinator is not up yet
            return None
        both = {"tiny-room", "tiny-forward"} <= {n for n, v in s["scenes"].items() if v["count"] > 0}
        return s if both and s["learner"].get("steps", 0) >= 2 else None
    stats = wait_for(training, 1800, "both scenes in the buffer and learner steps", progress=progress)
    assert stats["workers"]["alive"] == 2 and stats["workers"]["restarts"] == 0 and stats["workers"]["pending"] == 0

    # a worker Ray cannot place (more of node2 than the cluster has) is reported as pending, with
    # what it waits for, by `nsf attach` (exit 1), `nsf stats`, and withdrawn by `nsf detach`
    assert main(["attach", "synth:waiting:objects", *address, "--workspace", str(ws), "--resources", "node2=100",
                 "--wait", "5"]) == 1
    out = capsys.readouterr().out
    assert "started" not in out
    assert "nsf attach: waiting#0 pending after 5 s: needs 100 node2, 10 free on the cluster" in out, out
    pending = stats_now()["workers"]
    assert pending["pending"] == 1 and pending["alive"] == 2
    assert pending["per_worker"]["waiting#0"]["state"] == "pending"
    assert pending["per_worker"]["waiting#0"]["waiting"] == "needs 100 node2, 10 free on the cluster"
    monkeypatch.setenv("COLUMNS", "250")            # the tables' width: no cell cut short
    assert main(["stats", *address]) == 0
    row = [line for line in capsys.readouterr().out.splitlines() if "waiting#0" in line]
    assert row and "pending" in row[0] and "needs 100 node2, 10 free on the cluster" in row[0], row
    assert main(["detach", "waiting", *address]) == 0
    assert stats_now()["workers"]["per_worker"]["waiting#0"]["state"] == "withdrawn"
    names = lambda: {a["name"] for a in ray.util.list_named_actors(all_namespaces=True) if a["namespace"] == namespace}  # noqa: E731
    wait_for(lambda: "worker:waiting#0" not in names(), 120, "the withdrawn worker's actor to go")

    # a third scene attached at runtime, on the second node, grows to its balanced share
    assert main(["attach", "synth:third:objects", *address, "--workspace", str(ws), "--resources", "node2=1",
                 "--wait", "900"]) == 0      # returns once the worker started (a busy machine: minutes)
    assert "started third#0" in capsys.readouterr().out

    # SIGKILL a worker process: Ray restarts the actor and it produces again
    victim = stats["workers"]["per_worker"]["tiny-room#0"]
    os.kill(victim["pid"], signal.SIGKILL)

    def restarted():
        w = stats_now()["workers"]["per_worker"]["tiny-room#0"]
        return w if w["restarts"] == 1 and w["pid"] != victim["pid"] and w["rendered"] >= 2 else None
    wait_for(restarted, 1800, "the killed worker to be restarted and render again", progress=progress)
    share = wait_for(lambda: stats_now()["scenes"].get("third", {}).get("count", 0) >= CAPACITY // 3,
                     1800, "the attached scene's balanced share", progress=progress)
    assert share

    capsys.readouterr()
    assert main(["stats", "--json", *address]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert set(stats["scenes"]) == {"tiny-room", "tiny-forward", "third"}
    assert all(s["count"] > 0 for s in stats["scenes"].values())
    assert stats["workers"]["restarts"] == 1 and stats["workers"]["alive"] == 3 and stats["workers"]["pending"] == 0
    assert stats["workers"]["per_scene"]["third"]["alive"] == 1
    nodes = {w["scene"]: w["node"] for w in stats["workers"]["per_worker"].values() if w["state"] != "withdrawn"}
    assert nodes["third"] != nodes["tiny-room"] == nodes["tiny-forward"]     # both nodes, one store
    head = {n["NodeID"] for n in ray.nodes() if n["Resources"].get("head")}
    assert nodes["tiny-room"] in head and nodes["third"] not in head
    learner = stats["learner"]
    assert learner["verified_samples"] >= 2 * learner["steps"] > 0 and learner["torn_samples"] == 0
    assert stats["failed_validation"] == 0 and stats["corrupt_rows"] == 0

    def exported():
        # Prometheus names: "ray_" + the metric's name + its unit suffix ("_1" in Ray 2.61's exporter)
        lines = [line for line in _metrics_text(cluster).splitlines() if line.startswith("ray_nsf_")]
        named = lambda name: [line for line in lines if re.match(rf"ray_{name}(_1)?{{", line)]  # noqa: E731
        share = any('scene="third"' in line for line in named("nsf_scene_share"))
        fill = bool(named("nsf_buffer_fill"))
        steps = any(not line.endswith(" 0.0") for line in named("nsf_learner_steps"))
        return share and fill and steps
    wait_for(exported, 1800, "the job's Ray metrics (fill, the attached scene's share, learner steps)",
             progress=progress)

    assert main(["detach", "third", *address]) == 0
    after = stats_now()["workers"]["per_worker"]["third#0"]
    assert after["state"] == "exited" and not after["alive"]

    driver.send_signal(signal.SIGTERM)
    driver.wait(timeout=300)
    out = log.read_text()
    assert driver.returncode == 0, out[-3000:]
    assert "nsf run: warning" not in out            # the job's own demands fit the cluster
    summary = [line for line in out.splitlines() if line.startswith("nsf run: stopped at step")]
    assert summary, out[-3000:]
    step = int(summary[0].split("step ")[1].split("/")[0])
    assert (ws / "runs" / "tiny" / "checkpoints" / f"step_{step:07d}.pt").is_file()
    from nsf.job.cluster.actors import HUB_NAME
    with pytest.raises(ValueError):
        ray.get_actor(HUB_NAME, namespace=namespace)               # the job's actors are gone
    capsys.readouterr()
    assert main(["stats", str(ws / "buffers" / "tiny"), "--json"]) == 0
    offline = json.loads(capsys.readouterr().out)
    assert offline["ready"] == CAPACITY and set(offline["scenes"]) == {"tiny-room", "tiny-forward", "third"}
    assert offline["writing"] == 0


def test_attach_without_a_running_job_is_a_one_line_error(cluster, namespace, tmp_path, capsys):
    assert main(["attach", "synth:x", "--address", cluster["address"], "--namespace", namespace,
                 "--workspace", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"no running job in Ray namespace {namespace!r}" in err


@pytest.mark.timeout(2400)
def test_ray_job_submit_runs_the_job(cluster, namespace, tmp_path):
    """`ray job submit --working-dir .` of the tiny job; the entrypoint names the project's
    interpreter by its absolute path (the job's shell does not have the venv on PATH). Each
    worker asks for 6 of node2's 10: the driver warns that the job needs more than the cluster
    has, one worker waits as pending, and the job still trains on the other's scene."""
    ws = tmp_path / "ws"
    small = [s for s in SMALL if not s.startswith(("learner.steps", "workers.resources"))]
    entry = [sys.executable, "-m", "nsf", "run", "configs/job-tiny.yaml", "--workspace", str(ws), *sets(small),
             "--set", "learner.steps=6", "--set", "runtime.status_every=0.01",   # a line per step: 6 may take < 1 s
             "--set", f"runtime.namespace={namespace}",
             "--set", "workers.resources.node2=6"]
    submission = f"nsf-{namespace}"
    try:
        result = subprocess.run([str(RAY), "job", "submit", "--address", cluster["dashboard"], "--working-dir", ".",
                                 "--submission-id", submission, "--", *entry], capture_output=True, text=True, cwd=ROOT,
                                timeout=1800, env=dict(os.environ, OMP_NUM_THREADS="1"))
    finally:   # a job left running (the submit timed out or was interrupted) is stopped
        subprocess.run([str(RAY), "job", "stop", "--address", cluster["dashboard"], submission],
                       capture_output=True, timeout=120)
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-3000:]
    assert "nsf run: warning: the job (2 workers and the learner) needs 12 node2, 10 free on the cluster" in out, out[-3000:]
    assert "1 pending" in out
    assert "nsf run: finished at step 6/6" in out
    assert any(line.startswith("nsf run: step ") for line in out.splitlines())   # learner steps in the job logs
    assert (ws / "runs" / "tiny" / "checkpoints" / "step_0000006.pt").is_file()


@pytest.mark.timeout(2400)
def test_the_real_job_trains_on_real_captures_on_ray(cluster, namespace, tmp_path, capsys):
    """configs/job-real.yaml made small (conftest.REAL_SMALL: fern and fountain-P11, tiny NeRFs)
    on the cluster: the driver adds and fits both captures, a worker actor per capture renders
    them, the learner actor trains on both."""
    for name in ("fern", "fountain-P11"):
        require_data("scenes", name)
    from nsf.job.run_lock import LOCK_NAME, RunLock
    ws = tmp_path / "ws"

    def run_job():
        return subprocess.run([sys.executable, "-m", "nsf", "run", str(REAL), "--address", cluster["address"],
                               "--workspace", str(ws), *sets(REAL_SMALL), "--set", f"runtime.namespace={namespace}",
                               "--set", "workers.num_cpus=0.5", "--set", "runtime.learner_num_cpus=0.5"],
                              cwd=ROOT, capture_output=True, text=True, timeout=2000,
                              env=dict(os.environ, OMP_NUM_THREADS="1"))

    with RunLock(ws / "runs" / "real", "test"):   # another owner: refused once connected, before any scene
        held = run_job()
    assert held.returncode == 2 and "is in use by test" in held.stderr, held.stderr[-2000:]
    assert not (ws / "scenes").exists() and not (ws / "buffers").exists()
    result = run_job()
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-3000:]
    assert "nsf run: finished at step 3/3" in out, out[-3000:]
    assert not (ws / "runs" / "real" / LOCK_NAME).exists()   # released at the end
    assert main(["stats", str(ws / "buffers" / "real"), "--json"]) == 0
    scenes = json.loads(capsys.readouterr().out)["scenes"]
    assert set(scenes) == {"fern", "fountain-P11"} and all(s["count"] >= 1 for s in scenes.values()), scenes


def test_a_wrong_token_is_refused_with_a_one_line_error(cluster):
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32))
    began = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "nsf", "stats", "--json", "--address", cluster["address"]],
                            capture_output=True, text=True, env=env, timeout=120, cwd=ROOT)
    assert time.monotonic() - began < 30
    assert result.returncode == 2
    lines = [line for line in (result.stdout + result.stderr).splitlines() if line.strip()]
    assert lines == [f"nsf: error: the Ray cluster at {cluster['address']} rejected the token from $RAY_AUTH_TOKEN: "
                     f"use the cluster's own token (`ray get-auth-token` on its head)"], lines   # no Ray log lines
