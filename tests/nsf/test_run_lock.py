"""One owner per run folder: the RunLock on a real folder (refused while held, renewed, released,
a dead or silent holder's lock taken over), and the commands that write a run folder taking it:
two real `nsf run --local` processes of one job and `nsf train` (the Ray driver: test_job_ray.py)."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import sets
from nsf.cli import main
from nsf.errors import JobError
from nsf.job.run_lock import LOCK_NAME, RunLock

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _write(folder: Path, **record) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    now = time.time()
    (folder / LOCK_NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "token": "old",
                                                "command": "nsf run", "started": now, "heartbeat": now, **record}))


def test_a_held_lock_refuses_a_second_owner_and_is_released(tmp_path):
    folder = tmp_path / "runs" / "job"
    with RunLock(folder, "nsf run", renew_seconds=0.2) as lock:
        record = json.loads((folder / LOCK_NAME).read_text())
        assert (record["pid"], record["host"], record["token"]) == (os.getpid(), socket.gethostname(), lock.token)
        with pytest.raises(JobError) as refused:
            RunLock(folder, "nsf train").acquire()
        message = str(refused.value)
        assert "\n" not in message and f"pid {os.getpid()}" in message and socket.gethostname() in message
        assert message.startswith(f"run folder {folder} is in use by nsf run on host") and "since 20" in message
        deadline = time.monotonic() + 60
        while json.loads((folder / LOCK_NAME).read_text())["heartbeat"] <= record["heartbeat"]:
            assert time.monotonic() < deadline, "the heartbeat was never renewed"
            time.sleep(0.1)
    assert not (folder / LOCK_NAME).exists()
    assert not folder.exists()                      # made by the lock, nothing else written: removed again
    with RunLock(folder, "nsf run"):                # free again
        (folder / "metrics.csv").write_text("step\n")
    assert folder.is_dir() and not (folder / LOCK_NAME).exists()


def test_a_lock_on_another_host_with_a_fresh_heartbeat_is_refused(tmp_path):
    folder = tmp_path / "run"
    _write(folder, host="elsewhere", pid=4242)
    with pytest.raises(JobError, match="in use by nsf run on host elsewhere, pid 4242, since"):
        RunLock(folder, "nsf run").acquire()
    assert json.loads((folder / LOCK_NAME).read_text())["token"] == "old"     # left as it was


@pytest.mark.parametrize("stale", ["dead pid", "old heartbeat"])
def test_a_stale_lock_is_taken_over_with_one_line(tmp_path, capsys, stale):
    folder = tmp_path / "run"
    if stale == "dead pid":
        pid = _dead_pid()
        _write(folder, pid=pid)
        why = "its process is gone"
    else:
        pid = 4242
        _write(folder, host="elsewhere", pid=pid, heartbeat=time.time() - 3600)
        why = "no heartbeat for"
    with RunLock(folder, "nsf run") as lock:
        assert json.loads((folder / LOCK_NAME).read_text())["token"] == lock.token
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"nsf run: took over the lock of {folder} from nsf run on host")
    assert f"pid {pid}" in lines[0] and why in lines[0]
    assert not (folder / LOCK_NAME).exists()


def test_nsf_train_takes_the_run_folder_lock(tmp_path, capsys):
    ws = tmp_path / "ws"
    (ws / "buffers" / "b").mkdir(parents=True)
    with RunLock(ws / "runs" / "mine", "nsf run"):
        code = main(["train", "tiny", "--buffer", "b", "--run", "mine", "--workspace", str(ws)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1, err
    assert f"run folder {(ws / 'runs' / 'mine')} is in use by nsf run" in err[0] and f"pid {os.getpid()}" in err[0]


@pytest.mark.slow
def test_two_local_runs_of_one_job_the_second_is_refused(tmp_path):
    """The first `nsf run --local` holds the lock from before its scenes are made; the second,
    started meanwhile, exits non-zero with one line naming the first's pid; Ctrl-C of the first
    releases the lock."""
    ws = tmp_path / "ws"
    small = ["synth.width=64", "synth.height=48", "synth.views=6", "nerf.fit.steps=400", "buffer.capacity=16",
             "buffer.height=48", "buffer.width=64", "buffer.min_fill=4", "learner.crop=[48,64]",
             "learner.steps=100000", "learner.checkpoint_every=100000", "learner.image_every=0",
             "workers.renderer=exact"]
    command = [sys.executable, "-m", "nsf", "run", str(TINY), "--local", "--workspace", str(ws), *sets(small)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = ws / "runs" / "tiny" / LOCK_NAME
    try:
        deadline = time.monotonic() + 300
        while not lock.exists():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first run never took the lock"
            time.sleep(0.2)
        second = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        err = second.stderr.strip().splitlines()
        assert second.returncode != 0 and len(err) == 1, (second.returncode, second.stderr[-2000:])
        assert f"is in use by nsf run on host {socket.gethostname()}, pid {first.pid}, since" in err[0]
        assert first.poll() is None                   # the first carries on
    finally:
        first.send_signal(signal.SIGINT)
        try:
            first.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            first.kill()
            first.communicate()
    assert not lock.exists()


def test_a_live_process_on_this_host_keeps_its_lock_however_old_its_heartbeat(tmp_path):
    """A run stopped with Ctrl-Z (or whose renewals fail) for longer than the TTL still lives:
    its lock is not taken over."""
    folder = tmp_path / "run"
    _write(folder, pid=os.getpid(), heartbeat=time.time() - 3600)
    with pytest.raises(JobError, match=f"is in use by nsf run on host .*, pid {os.getpid()}, since"):
        RunLock(folder, "nsf run").acquire()
    assert json.loads((folder / LOCK_NAME).read_text())["token"] == "old"


def test_a_lock_on_an_object_store_refuses_a_second_driver_and_takes_over_a_silent_one(s3, capsys):
    """With runtime.storage the lock is an object on the store (here a local S3 server), so two
    drivers on machines that share no disk meet there: while one holds it (its heartbeat renewed
    on the store) the other is refused in one line; released, the object is gone; a holder on
    another host whose heartbeat stopped is taken over."""
    import s3fs
    root, options = s3
    run = f"{root}/nsf/runs/job"
    fs = s3fs.S3FileSystem(**options, skip_instance_cache=True)
    lock_object = f"{run.removeprefix('s3://')}/{LOCK_NAME}"

    def held() -> dict:
        fs.invalidate_cache()
        return json.loads(fs.cat_file(lock_object))

    with RunLock(run, "nsf run", options, renew_seconds=0.2) as lock:
        first = held()
        assert (first["token"], first["pid"], first["host"]) == (lock.token, os.getpid(), socket.gethostname())
        with pytest.raises(JobError) as refused:
            RunLock(run, "nsf run", options).acquire()
        assert str(refused.value).startswith(f"run folder {run} is in use by nsf run on host {socket.gethostname()}, "
                                             f"pid {os.getpid()}, since") and "\n" not in str(refused.value)
        deadline = time.monotonic() + 60
        while held()["heartbeat"] <= first["heartbeat"]:
            assert time.monotonic() < deadline, "the heartbeat was never renewed on the store"
            time.sleep(0.1)
    fs.invalidate_cache()
    assert not fs.exists(lock_object)

    fs.pipe_file(lock_object, json.dumps({"host": "elsewhere", "pid": 4242, "token": "old", "command": "nsf run",
                                          "started": time.time(), "heartbeat": time.time()}).encode())
    with pytest.raises(JobError, match="in use by nsf run on host elsewhere, pid 4242"):   # a fresh heartbeat
        RunLock(run, "nsf run", options).acquire()
    fs.pipe_file(lock_object, json.dumps({**held(), "heartbeat": time.time() - 3600}).encode())
    with RunLock(run, "nsf run", options) as lock:
        assert held()["token"] == lock.token
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"nsf run: took over the lock of {run} from nsf run on host "
                                                   f"elsewhere, pid 4242") and "no heartbeat for" in lines[0]
