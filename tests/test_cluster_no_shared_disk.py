"""A Ray cluster whose nodes share no disk (issue 34), following README "A cluster": the buffer,
the run folder and the scenes on an S3-compatible server (moto's, on 127.0.0.1: conftest.s3),
the code sent with each actor (runtime.ship_code), the cluster's token.

Two Ray nodes on this machine; the second ("blind", custom resource `blind`) runs in its own
mount namespace (`unshare --mount --propagation private`) with a tmpfs over the workspace and over
each of our package folders, so a process placed there sees neither the scenes, the buffer, the
run nor our code on this disk. Every scene worker asks for `blind`. The job trains; `nsf attach`
adds a scene that only the driver's side has and it fills its share; `nsf stats` shows every
scene; a worker SIGKILLed on the blind node is restarted by Ray and writes again; `--resume`
continues from the checkpoint on S3; `nsf buffer verify` passes and `nsf buffer check` counts 0
torn, 0 lost. Waits follow the job's progress (conftest.wait_for), so a busy machine only slows it.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import s3fs

from conftest import free_port, sets, two_node_cluster, wait_for
from nsf.cli import main

pytestmark = [pytest.mark.ray, pytest.mark.slow, pytest.mark.usefixtures("remote_caches")]

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "job-tiny.yaml"
PACKAGES = ("common", "buffer", "factory", "learner", "nsf", "configs")
CAPACITY = 12
# 64x48 procedural scenes rendered exactly into a 12-slot buffer; every worker on the blind node
SMALL = ["synth.width=64", "synth.height=48", "synth.views=6", f"buffer.capacity={CAPACITY}", "buffer.height=48",
         "buffer.width=64", "buffer.min_fill=4", "buffer.samples_per_insert=0", "workers.renderer=exact",
         "workers.num_cpus=0.25", "workers.resources.blind=1", "learner.crop=[48,64]", "learner.steps=1000",
         "learner.checkpoint_every=5", "learner.image_every=0", "runtime.learner_num_cpus=0.5",
         "runtime.status_every=2", "runtime.ship_code=true"]


def storage(root: str, options: dict) -> list[str]:
    inline = ", ".join(f"{k}: {v}" for k, v in options.items())
    return [f"runtime.storage={root}/nsf", f"buffer.storage_options={{{inline}}}"]


@pytest.fixture
def blind_cluster(tmp_path, tmp_path_factory, s3):
    """A head node (2 CPUs) and a blind node (2 CPUs, resource blind) that cannot see `ws` nor our
    packages -> {"address", "ws", "s3": (root, options)}; nodes stopped at the end."""
    ws = tmp_path / "ws"
    ws.mkdir()
    hidden = [ws, *(ROOT / name for name in PACKAGES)]
    mounts = " && ".join(f"mount -t tmpfs nsf-blind {path}" for path in hidden)

    def blind(argv: list[str]) -> list[str]:                 # the node's processes: in a namespace of their own
        return ["unshare", "--mount", "--propagation", "private", "sh", "-c", f"{mounts} && exec {shlex.join(argv)}"]

    head = ["--num-cpus=2", '--resources={"head": 100}', "--include-dashboard=false",
            f"--ray-client-server-port={free_port()}", f"--metrics-export-port={free_port()}"]
    second = ["--num-cpus=2", '--resources={"blind": 10}', f"--metrics-export-port={free_port()}"]
    # a short temporary folder: Ray's socket paths have a length limit
    with two_node_cluster(tmp_path_factory.mktemp("ray"), head, second, wrap=blind) as address:
        yield {"address": address, "ws": ws, "s3": s3}


@pytest.mark.timeout(3600)
def test_a_cluster_without_a_shared_disk_trains_attaches_restarts_and_resumes(blind_cluster, namespace, drivers,
                                                                               tmp_path, capsys):
    import ray

    from nsf.job.cluster.actors import code_env
    from nsf.job.cluster.attach import live_stats
    from nsf.jobconfig import load_job
    address, ws = blind_cluster["address"], blind_cluster["ws"]
    root, options = blind_cluster["s3"]
    job = [*sets(SMALL), *sets(storage(root, options)), "--set", f"runtime.namespace={namespace}"]
    config = load_job(TINY, ws, [item for item in job if item != "--set"])
    blind = next(n["NodeID"] for n in ray.nodes() if n["Alive"] and "blind" in n["Resources"])

    # the blind node: an empty workspace, our code only from the job's runtime_env (a driver of
    # its own: Ray takes local folders as py_modules only per job)
    (ws / "here").write_text("the driver's side")
    probe = ("import json, os, sys, ray\n"
             "ray.init(address=sys.argv[1], runtime_env=json.loads(sys.argv[2]), log_to_driver=False)\n"
             "@ray.remote(num_cpus=0, resources={'blind': 1})\n"
             "def look(folder):\n"
             "    import nsf\n"
             "    return [nsf.__file__, os.listdir(folder)]\n"
             "print(json.dumps(ray.get(look.remote(sys.argv[3]))))\n")
    looked = subprocess.run([sys.executable, "-c", probe, address, json.dumps(code_env(config)), str(ws)],
                            capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert looked.returncode == 0, looked.stderr[-2000:]
    code, listed = json.loads(looked.stdout.strip().splitlines()[-1])
    assert listed == [] and not code.startswith(str(ROOT)), (code, listed)

    log = tmp_path / "driver.log"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "nsf", "run", str(TINY), "--address", address, "--workspace", str(ws), *job]
    stats_now = lambda: live_stats(address, namespace)  # noqa: E731

    def progress():
        try:
            s = stats_now()
        except Exception:  # noqa: BLE001 - the job's hub is not up yet
            return log.stat().st_size if log.exists() else 0
        return s["learner"].get("steps", 0), s["inserts"], sum(w.get("rendered", 0) for w in s["workers"]["per_worker"].values())

    with log.open("w") as out:
        drivers.append(subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT))
    driver = drivers[0]

    def training():
        assert driver.poll() is None, log.read_text()[-3000:]
        try:
            s = stats_now()
        except Exception:  # noqa: BLE001 - the hub is not up yet
            return None
        both = {"tiny-room", "tiny-forward"} <= {n for n, v in s["scenes"].items() if v["count"] > 0}
        return s if both and s["learner"].get("steps", 0) >= 2 else None
    stats = wait_for(training, 1800, "both scenes in the buffer and learner steps", progress=progress)
    assert {w["node"] for w in stats["workers"]["per_worker"].values()} == {blind}
    text = log.read_text()
    for scene in ("tiny-room", "tiny-forward"):
        assert re.search(rf"nsf: scene '{scene}' for the workers: {root}/nsf/scenes/{scene}/[0-9a-f]{{16}} "
                         rf"\([\d,]+ bytes stored now\)", text), text[-3000:]

    # a scene only the driver's side has, attached while the job runs, fills its share
    assert main(["attach", "synth:late:forward", "--address", address, "--namespace", namespace,
                 "--workspace", str(ws), "--wait", "900"]) == 0
    out = capsys.readouterr().out
    assert "started late#0" in out and f"{root}/nsf/scenes/late/" in out, out
    wait_for(lambda: stats_now()["scenes"].get("late", {}).get("count", 0) >= CAPACITY // 3, 1800,
             "the attached scene's share", progress=progress)

    # SIGKILL a worker on the blind node: Ray restarts it there and it writes again
    victim = stats_now()["workers"]["per_worker"]["tiny-room#0"]
    os.kill(victim["pid"], signal.SIGKILL)

    def restarted():
        w = stats_now()["workers"]["per_worker"]["tiny-room#0"]
        return w if w["restarts"] == 1 and w["pid"] != victim["pid"] and w["rendered"] >= 2 else None
    again = wait_for(restarted, 1800, "the killed worker restarted, rendering again", progress=progress)
    assert again["node"] == blind

    capsys.readouterr()
    assert main(["stats", "--json", "--address", address, "--namespace", namespace]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert set(stats["scenes"]) == {"tiny-room", "tiny-forward", "late"}
    assert all(s["count"] > 0 for s in stats["scenes"].values())
    assert stats["workers"]["restarts"] == 1 and stats["workers"]["alive"] == 3

    driver.send_signal(signal.SIGINT)
    assert driver.wait(timeout=600) == 0, log.read_text()[-3000:]
    text = log.read_text()
    stopped = int(re.search(r"nsf run: stopped at step (\d+)/", text).group(1))
    run = f"{root}/nsf/runs/tiny"
    assert f"{run}/checkpoints/step_{stopped:07d}.pt" in text
    assert not (ws / "runs" / "tiny" / "checkpoints").exists()

    # --resume (a new driver) goes on from the checkpoint on S3
    resumed = subprocess.run([*command, "--set", f"learner.steps={stopped + 3}", "--resume"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=1800)
    assert resumed.returncode == 0, (resumed.stdout + resumed.stderr)[-3000:]
    assert f"nsf run: finished at step {stopped + 3}/{stopped + 3}" in resumed.stdout
    fs = s3fs.S3FileSystem(**options, skip_instance_cache=True)
    assert fs.exists(f"{run[5:]}/checkpoints/step_{stopped + 3:07d}.pt")
    # nothing lost: every slot of the job's buffer whole; the store's own check on S3
    flags = [arg for key, value in options.items() for arg in ("--storage-option", f"{key}={value}")]
    capsys.readouterr()
    assert main(["buffer", "verify", f"{root}/nsf/buffers/tiny", *flags]) == 0
    assert "buffer verify: PASS" in capsys.readouterr().out
    assert main(["buffer", "check", f"{root}/nsf/checks", "--writers", "2", "--seconds", "3", "--json", *flags]) == 0
    check = json.loads(capsys.readouterr().out)
    assert (check["torn"], check["lost_committed"]) == (0, 0) and check["writes"] > 0
    shutil.rmtree(ws, ignore_errors=True)
