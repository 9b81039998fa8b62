"""A job is checked before anything expensive runs (a bad buffer location, scene, model or device
fails at once, with nothing made or fitted), a scene without a NeRF is announced with its budget
before it is fitted, and `--resume` falls back past a damaged newest checkpoint (local mode)."""
from __future__ import annotations

from pathlib import Path

import pytest

from conftest import sets
from nsf.cli import main
from nsf.job.local import run_local
from nsf.jobconfig import load_job

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"
# One 64x48 procedural scene of 6 views, its NeRF fitted for 10 steps, 64x48 samples, a 16-slot
# buffer, the tiny network checkpointed every step.
SMALL = ["scenes=[synth:small:forward]", "synth.width=64", "synth.height=48", "synth.views=6",
         "nerf.fit.steps=10", "nerf.render.samples=16", "nerf.render.background=black", "buffer.capacity=16",
         "buffer.height=48", "buffer.width=64", "buffer.min_fill=4", "workers.triplets.min_ao_fraction=0.0",
         "learner.crop=[48,64]", "learner.checkpoint_every=1", "learner.log_every=1", "learner.image_every=0",
         "learner.augment.enabled=false"]


@pytest.mark.parametrize("runtime", [["--local"], []], ids=["local", "ray"])
def test_a_file_as_buffer_fails_before_any_scene_is_made_or_fitted(tmp_path, capsys, runtime):
    ws = tmp_path / "ws"
    text = tmp_path / "notes.txt"
    text.write_text("abc")
    assert main(["run", str(TINY), *runtime, "--workspace", str(ws), "--set", f"buffer.url={text}"]) == 2
    out, err = capsys.readouterr()
    assert err.strip() == (f"nsf: error: buffer.url: {text} is a file, not a buffer: point the buffer at a "
                           f"new folder or an existing buffer")
    assert "fitting" not in out
    assert not (ws / "scenes").exists()          # nothing made, nothing fitted
    assert text.read_text() == "abc"             # the file is left as it was
    if not runtime:
        import ray
        assert not ray.is_initialized()          # refused before Ray was started or joined


@pytest.mark.parametrize("overrides, message", [
    (["buffer.url={file}/buf"], "is a file, not a folder"),
    (["scenes=[synth:a, lab]"], "scene 'lab' not found in"),
    (["scenes=[synth:a, 'desk={tmp}/missing.mp4']"], "scene 'desk': capture"),
    (["scenes=['desk={tmp}']", "workers.renderer=exact"], "workers.renderer is exact but it is not a procedural"),
    (["learner.model=tinyy"], "learner: unknown model preset 'tinyy'"),
    (["learner.crop=[60,90]", "buffer.height=64", "buffer.width=96"], "learner: train crop [60, 90]"),
    (["workers.device=gpu"], "workers.device: device 'gpu' is not a device"),
    (["learner.device=cuda:7"], "learner.device: device 'cuda:7': this machine has"),
    (["buffer.capacity=32"], "store holds"),                       # an existing store of another shape
    ([], "already holds checkpoints: resume it"),                 # a run folder with checkpoints, no --resume
])
def test_job_problems_fail_before_any_scene_is_made(tmp_path, capsys, overrides, message):
    from buffer import BufferConfig, Store
    ws = tmp_path / "ws"
    (tmp_path / "file").write_text("x")
    overrides = [o.format(file=tmp_path / "file", tmp=tmp_path) for o in overrides]
    if message == "store holds":
        config = BufferConfig(url=str(ws / "buffers" / "tiny"), capacity=16, height=64, width=96, min_fill=1)
        Store.create(config.url, config.capacity, config.height, config.width)
    if "checkpoints" in message:
        (ws / "runs" / "tiny" / "checkpoints").mkdir(parents=True)
        (ws / "runs" / "tiny" / "checkpoints" / "step_0000010.pt").write_bytes(b"")
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *sets(overrides)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nsf: error: ") and message in lines[0], err
    assert "fitting" not in out and not (ws / "scenes").exists()


@pytest.mark.slow
def test_fit_is_announced_and_resume_skips_a_damaged_checkpoint(tmp_path, capsys):
    ws = tmp_path / "ws"
    checkpoints = ws / "runs" / "tiny" / "checkpoints"
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *sets(SMALL + ["learner.steps=2"])]) == 0
    out = capsys.readouterr().out
    announced = out.index("nsf: scene 'small' has no NeRF: fitting it now (preset tiny, 10 steps)")
    assert announced < out.index("nsf: fitted scene 'small'")
    assert sorted(p.name for p in checkpoints.iterdir()) == ["step_0000001.pt", "step_0000002.pt"]

    newest = checkpoints / "step_0000002.pt"
    newest.write_bytes(newest.read_bytes()[:4096])                # cut short, as by a full disk
    summary = run_local(load_job(TINY, ws, SMALL + ["learner.steps=3"]), ws, resume=True)
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert warnings == [f"warning: checkpoint {newest} is damaged (it does not load); renamed it to "
                        f"step_0000002.pt.damaged and resuming from step_0000001.pt"]
    assert (checkpoints / "step_0000002.pt.damaged").stat().st_size == 4096     # kept, set aside
    assert summary["steps"] == 3 and summary["checkpoint"] == str(checkpoints / "step_0000003.pt")
    assert summary["learner"]["verified_samples"] == 2 * (3 - 1)     # steps 2 and 3: resumed at step 1
    assert "has no NeRF" not in capsys.readouterr().out            # fitted once
