"""The streaming job in local mode (one process, no Ray): job config loading, the job hub, and a
real run over two procedural scenes fitted with tiny NeRFs — the buffer fills with both scenes,
the loss falls, a SIGTERM stops it with a checkpoint, --resume continues from it."""
from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from buffer import BufferConfig, Writer
from conftest import TINY_SMALL, sets
from nsf import stats_live
from nsf.cli import main
from nsf.config import ConfigError, from_dict, to_dict
from nsf.errors import JobError
from nsf.job.parts import worker_seed
from nsf.job.hub import JobHub
from nsf.job.local import run_local
from nsf.job.scenes import parse_entry
from nsf.jobconfig import JobConfig, load_job

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Renderer and learner share this process in local mode: one torch thread each step (two
    threads on shared cores slow the loop down many times over)."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_job_config_presets_sizes_and_round_trip(tmp_path):
    config = load_job(TINY, tmp_path)
    assert config.buffer.url == str(tmp_path / "buffers" / "tiny")
    assert (config.workers.triplets.height, config.workers.triplets.width) == (config.buffer.height, config.buffer.width)
    assert config.workers.triplets.disparity_range == (2.0, 16.0)          # the job's key over the preset's
    assert config.workers.triplets.jitter_rotation_deg == 3.0             # from configs/triplets-default.yaml
    assert config.nerf.preset == "tiny" and config.nerf.encoder.resolution == 96
    assert config.learner.model == "tiny" and config.learner.iters == 8 and config.learner.crop == (64, 96)
    assert from_dict(JobConfig, to_dict(config)) == config               # what crosses Ray is plain values
    overridden = load_job(TINY, tmp_path, ["buffer.height=48", "buffer.width=64", "learner.crop=[48,64]"])
    assert (overridden.workers.triplets.height, overridden.workers.triplets.width) == (48, 64)


def test_job_config_errors_name_the_key(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"^--set learner.stpes=3: unknown key"):
        load_job(TINY, tmp_path, ["learner.stpes=3"])
    with pytest.raises(ConfigError, match="learner.crop .* larger than the buffer"):
        load_job(TINY, tmp_path, ["learner.crop=[128,256]"])
    with pytest.raises(ConfigError, match="workers.triplets height/width 32/32 differ from the buffer"):
        load_job(TINY, tmp_path, ["workers.triplets.height=32", "workers.triplets.width=32"])
    assert main(["run", str(TINY), "--local", "--workspace", str(tmp_path), "--set", "runtime.mode=cloud"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["nsf: error: --set runtime.mode=cloud: expected one of ['local', 'ray'], got 'cloud'"]


def test_scene_entries(tmp_path):
    assert parse_entry("synth:a") == parse_entry("synth:a:room")
    assert parse_entry("synth:b:forward").layout == "forward"
    assert parse_entry("lab").kind == "workspace"
    capture = parse_entry("desk=/data/desk.mp4")
    assert (capture.kind, capture.name, capture.source) == ("capture", "desk", "/data/desk.mp4")
    assert parse_entry("./captures/kitchen").name == "kitchen"
    with pytest.raises(JobError, match="synth:NAME"):
        parse_entry("synth:")
    job = load_job(TINY, tmp_path)
    seeded = parse_entry("synth:c:objects:7")
    assert (seeded.layout, seeded.seed, seeded.synth_seed(job)) == ("objects", 7, 7)
    assert parse_entry("synth:c:objects").synth_seed(job) == job.synth.seed
    for bad in ("synth:c:objects:x", "synth:c:objects:-1", "synth:c:room:1:2"):
        with pytest.raises(JobError, match="SEED a non-negative integer"):
            parse_entry(bad)


def test_worker_seeds_differ_per_scene_index_and_restart_and_are_stable():
    seeds = [worker_seed(0, worker_id, restarts) for worker_id in ("room#0", "room#1", "forward#0", "forward#1")
             for restarts in (0, 1, 2)]
    assert len(set(seeds)) == len(seeds) and all(s >= 0 for s in seeds)
    assert worker_seed(1, "room#0", 0) != worker_seed(0, "room#0", 0)
    assert worker_seed(-1, "room#0", 0) >= 0                              # default_rng takes no negative seed
    # the same in every process: crc32 of the id, not Python's per-process salted hash()
    assert worker_seed(3, "room#1", 2) == 57679612018616696834
    code = "from nsf.job.parts import worker_seed; print(worker_seed(3, 'room#1', 2))"
    other = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": "random"})
    assert int(other.stdout) == worker_seed(3, "room#1", 2)


def test_hub_counts_restarts_and_stops_workers(tmp_path):
    from factory.scenes.synth import make_scene
    from factory.triplets.config import TripletConfig
    from factory.triplets.worker import SceneWorker
    root = tmp_path / "scenes" / "s"
    make_scene(root, "s", layout="forward", n_views=4, width=32, height=24)
    hub = JobHub(BufferConfig(url=str(tmp_path / "buf"), capacity=4, height=24, width=32, min_fill=1), {"name": "t"})
    try:
        assert hub.register_worker("s#0", "s", {"pid": 1}) == 0
        worker = SceneWorker(root, TripletConfig(height=24, width=32, disparity_range=(1.0, 4.0)), renderer="exact")
        slot = Writer(hub.coordinator.store, hub.coordinator).write(worker.next_triplet())
        assert hub.heartbeat("s#0", worker.stats()) is True
        assert hub.register_worker("s#0", "s", {"pid": 2}) == 1           # the same id again: a restart
        assert hub.heartbeat("s#0", worker.stats()) is True
        stats = hub.job_stats()
        assert stats["scenes"]["s"]["count"] == 1 and slot is not None
        assert stats["workers"]["restarts"] == 1 and stats["workers"]["alive"] == 1
        assert stats["workers"]["per_worker"]["s#0"]["pid"] == 2
        assert hub.stop_workers("s") == ["s#0"] and hub.heartbeat("s#0", worker.stats()) is False
        hub.worker_exited("s#0")
        stats = hub.job_stats()
        assert stats["workers"]["alive"] == 0
        console = Console(file=io.StringIO(), width=200)
        console.print(stats_live.view(stats))                           # the `nsf stats --watch` view
        text = console.file.getvalue()
        assert "s#0" in text and "exited" in text and "learner" in text
        assert hub.heartbeat("unknown#0", {}) is None     # not registered here: the worker registers again
    finally:
        hub.close()



def test_renders_the_quality_gate_rejects_reach_the_buffer_stats(tmp_path, capsys):
    import dataclasses

    from factory.errors import FactoryError
    from factory.scenes.synth import make_scene
    from factory.triplets.config import TripletConfig
    from factory.triplets.worker import SceneWorker
    root = tmp_path / "scenes" / "s"
    make_scene(root, "s", layout="forward", n_views=4, width=32, height=24)
    hub = JobHub(BufferConfig(url=str(tmp_path / "buf"), capacity=4, height=24, width=32, min_fill=1), {"name": "t"})
    try:
        hub.register_worker("s#0", "s", {"pid": 1})
        # a photometric threshold no render meets: every triplet is rejected by the gate
        strict = TripletConfig(height=24, width=32, disparity_range=(1.0, 4.0), max_warp_ratio=1e-9, max_attempts=2)
        worker = SceneWorker(root, strict, renderer="exact")
        with pytest.raises(FactoryError, match="photometric: 2"):
            worker.next_triplet()
        hub.heartbeat("s#0", worker.stats())
        hub.heartbeat("s#0", worker.stats())                      # the same counters again: nothing new
        worker.config = dataclasses.replace(strict, max_attempts=1)
        with pytest.raises(FactoryError):
            worker.next_triplet()
        hub.heartbeat("s#0", worker.stats())
        stats = hub.job_stats()
        assert stats["rejected"] == 3 and stats["rejected_reasons"] == {"photometric": 3}
        assert stats["scenes"]["s"]["rejected"] == 3 and stats["scenes"]["s"]["rejected_reasons"] == {"photometric": 3}
    finally:
        hub.close()
    capsys.readouterr()
    assert main(["stats", str(tmp_path / "buf"), "--json"]) == 0         # `nsf stats` of the store: the same
    shown = json.loads(capsys.readouterr().out)
    assert shown["rejected"] == 3 and shown["rejected_reasons"] == {"photometric": 3}


def test_a_scene_whose_renders_keep_failing_is_left_out_and_the_others_go_on(tmp_path, capsys):
    from factory.errors import FactoryError
    from factory.scenes.synth import make_scene
    from factory.triplets.config import TripletConfig
    from factory.triplets.worker import SceneWorker
    from nsf.job.local import Producer
    for name in ("good", "bad"):
        make_scene(tmp_path / "scenes" / name, name, layout="forward", n_views=4, width=32, height=24)
    config = TripletConfig(height=24, width=32, disparity_range=(1.0, 4.0), min_ao_fraction=0.0)
    strict = TripletConfig(height=24, width=32, disparity_range=(1.0, 4.0), max_warp_ratio=1e-9, max_attempts=2)
    hub = JobHub(BufferConfig(url=str(tmp_path / "buf"), capacity=8, height=24, width=32, min_fill=1), {"name": "t"})
    try:
        workers = {"bad#0": SceneWorker(tmp_path / "scenes" / "bad", strict, renderer="exact"),
                   "good#0": SceneWorker(tmp_path / "scenes" / "good", config, renderer="exact")}
        for worker_id in workers:
            hub.register_worker(worker_id, worker_id.partition("#")[0], {"pid": 1})
        producer = Producer(hub, workers)
        assert producer.produce(3) == 3
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "worker bad#0 stopped" in err and "goes on with 1 worker(s)" in err
        stats = hub.job_stats()
        assert stats["workers"]["failed"] == 1 and stats["ready"] == 3
        assert stats["scenes"]["good"]["count"] == 3 and stats["scenes"].get("bad", {}).get("count", 0) == 0
        alone = Producer(hub, {"bad#0": SceneWorker(tmp_path / "scenes" / "bad", strict, renderer="exact")})
        with pytest.raises(FactoryError, match="in a row failed"):     # no worker left: the job ends
            alone.produce(1)
    finally:
        hub.close()


def _read_metrics(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _fixed_batch_loss(model, store, config) -> float:
    """The NS loss of `model` on the store's first 4 slots, unaugmented (the same data for any model)."""
    import dataclasses

    import torch

    from learner.augment import TripletAugmenter
    from learner.losses import ns_loss
    slots = [store.read_slot(i)[0] for i in range(store.capacity)]
    batch = {name: torch.from_numpy(np.stack([a[name] for a in slots])) for name in ("left", "center", "right", "disparity")}
    batch["ao"] = torch.from_numpy(np.stack([a["ao"] for a in slots]).astype(np.float32))
    views = TripletAugmenter(dataclasses.replace(config.augment, enabled=False), config.crop)(batch)
    model.eval()
    with torch.no_grad():
        predictions = model(views.net_left, views.net_right, iters=config.iters)
        loss, _ = ns_loss(predictions, views.left, views.center, views.right, views.disparity, views.ao, config.loss)
    return float(loss)


def _sigterm_when(path: Path, timeout: float) -> threading.Thread:
    """SIGTERM this process once `path` exists (the job's handler turns it into a clean stop)."""
    def wait() -> None:
        deadline = time.monotonic() + timeout
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        if path.exists():
            os.kill(os.getpid(), signal.SIGTERM)
    thread = threading.Thread(target=wait, daemon=True)
    thread.start()
    return thread


@pytest.mark.slow
def test_local_job_trains_stops_on_sigterm_and_resumes(tmp_path, capsys):
    import torch

    from buffer import Store
    from learner.models import build_model, load_checkpoint
    ws = tmp_path / "ws"
    run_dir = ws / "runs" / "tiny"
    killer = _sigterm_when(run_dir / "checkpoints" / "step_0000006.pt", timeout=600)
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *sets(TINY_SMALL)]) == 0
    killer.join()
    out = capsys.readouterr().out
    summary = [line for line in out.splitlines() if line.startswith("nsf run: stopped at step")]
    assert summary, out[-2000:]
    stopped_at = int(summary[0].split("step ")[1].split("/")[0])
    assert 6 <= stopped_at < 20
    assert (run_dir / "checkpoints" / f"step_{stopped_at:07d}.pt").is_file()
    assert str(ws / "buffers" / "tiny") in summary[0]
    assert (ws / "scenes" / "tiny-room" / "nerf" / "model.pt").is_file()          # fitted on first use

    # resume: from the checkpoint of the stopped step, with the existing buffer
    config = load_job(TINY, ws, TINY_SMALL)
    summary = run_local(config, ws, resume=True)
    assert summary["steps"] == 20 and not summary["stopped"]
    assert summary["checkpoint"] == str(run_dir / "checkpoints" / "step_0000020.pt")
    assert summary["learner"]["verified_samples"] == 2 * (20 - stopped_at)
    assert summary["learner"]["torn_samples"] == 0
    rows = _read_metrics(run_dir)
    assert [int(r["step"]) for r in rows] == list(range(1, 21))      # one row per step, none repeated

    # the loss falls: the trained network against its initialisation, on the same buffer samples
    store = Store.open(config.buffer.url, read_only=True)
    torch.manual_seed(config.learner.seed)
    initial = _fixed_batch_loss(build_model(config.learner.model), store, config.learner)
    trained = _fixed_batch_loss(load_checkpoint(summary["checkpoint"])[0], store, config.learner)
    assert trained < 0.8 * initial, (initial, trained)

    capsys.readouterr()
    assert main(["stats", str(ws / "buffers" / "tiny"), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert set(stats["scenes"]) == {"tiny-room", "tiny-forward"}
    assert all(s["count"] >= 2 for s in stats["scenes"].values())
    assert stats["ready"] == 16 and stats["samples"] >= 2 * 20   # batch 2 per step, both runs



@pytest.mark.slow
def test_a_time_budget_ends_the_job_and_its_lr_schedule_across_resumes(tmp_path):
    """runtime.max_seconds is the learner's training time, whatever its speed: the job stops
    once its steps have taken that long, the one-cycle lr has annealed by then, and a resumed
    job keeps the same budget (spent: it stops before training another step)."""
    ws = tmp_path / "ws"
    budget = [*TINY_SMALL, "workers.renderer=exact", "learner.steps=100000", "learner.checkpoint_every=100000",
              "runtime.max_seconds=12"]
    summary = run_local(load_job(TINY, ws, budget), ws)
    assert summary["stopped"] and 2 <= summary["steps"] < 100000
    assert summary["learner"]["trained_seconds"] >= 12.0
    lrs = [float(r["lr"]) for r in _read_metrics(ws / "runs" / "tiny")]
    assert len(lrs) == summary["steps"]
    assert max(lrs) > 5 * lrs[-1], lrs                   # annealed by the end of the budget, not of the steps
    again = run_local(load_job(TINY, ws, budget), ws, resume=True)
    assert again["steps"] == summary["steps"] and again["stopped"]
    assert again["checkpoint"] == summary["checkpoint"]


@pytest.mark.slow
def test_a_capture_entry_is_added_and_fitted_once(tmp_path, capsys):
    """A NAME=PATH scene entry goes through the same import as `nsf scene add` (its summary
    line), its NeRF is fitted, and a second prepare touches neither."""
    from conftest import require_data

    from factory.nerf.model import checkpoint_path
    from nsf.job.scenes import prepare_scenes
    fern = require_data("scenes", "fern")
    ws = tmp_path / "ws"
    config = load_job(TINY, ws, ["nerf.fit.steps=2", "nerf.fit.max_seconds=6"])
    roots = prepare_scenes(config, ws, [f"fern={fern}"])
    out = capsys.readouterr().out
    assert roots == {"fern": (ws / "scenes" / "fern").resolve()}
    assert f"scene add: 'fern' from llff {fern}: 20 images 504x378" in out and "fitted scene 'fern'" in out
    model = checkpoint_path(roots["fern"])
    stamp = model.stat().st_mtime_ns
    assert prepare_scenes(config, ws, [f"fern={fern}"]) == roots
    again = capsys.readouterr().out.splitlines()   # only the line naming the NeRF it uses
    assert len(again) == 1 and again[0].startswith("nsf: scene 'fern' uses its NeRF: preset tiny") and "(done)" in again[0]
    assert model.stat().st_mtime_ns == stamp
