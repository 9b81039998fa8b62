"""`nsf scene fit` keeps its budget and its work: the wall budget covers the held-out PSNR
(sampled down to fit), model.pt and fit.json are written before that evaluation, SIGINT and
SIGTERM leave a usable checkpoint marked interrupted (exit 130), bad budgets are one-line errors."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from factory.errors import FactoryError
from factory.nerf import NerfConfig
from factory.nerf.heldout import PROBE_RAYS, describe, heldout_psnr, psnr
from factory.nerf.config import OccupancyConfig
from factory.nerf.lifecycle import model_paths
from factory.nerf.model import NerfModel, checkpoint_path, load_checkpoint
from factory.nerf.renderer import NerfRenderer
from factory.nerf.occupancy import REFRESH_POINTS_PER_SIDE, OccupancyGrid
from factory.nerf.views import RayBatches
from factory.nerf.volume_render import render_image
from factory.scene import Scene
from factory.nerf.space_model import resolve_space
from factory.scenes.synth import make_scene
from nsf.cli import build_parser, main
from nsf.config import load, resolve_preset

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--set", "fit.batch_rays=64", "--set", "fit.samples_per_batch=4096", "--set", "occupancy.warmup_steps=4",
         "--set", "occupancy.update_every=4"]


def test_heldout_psnr_is_exact_without_a_budget_and_a_random_sample_within_one(tmp_path):
    scene = make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=48, height=32, seed=2, texture_size=16)
    model = NerfModel(resolve_space(load(NerfConfig, resolve_preset("tiny", "nerf")), "procedural")[0],
                      scene.near, scene.far)
    ids = [0, 2]
    views = RayBatches(scene, ids, "cpu")
    err, matched = 0.0, 0.0
    for i in ids:                                                      # the whole views, rendered as images
        f = scene.frames[i]
        rgb = render_image(model, torch.tensor(f.K, dtype=torch.float32),
                           torch.tensor(f.cam_from_world, dtype=torch.float32), f.height, f.width,
                           scene.near, scene.far)["rgb"]
        photo = torch.from_numpy(scene.load_image(i)).float() / 255
        err += float(((rgb - photo) ** 2).sum())
        for c in range(3):                                             # the best gain and bias per channel
            p, y = rgb[..., c].reshape(-1).double().numpy(), photo[..., c].reshape(-1).double().numpy()
            design = np.stack([p, np.ones_like(p)], axis=1)
            matched += float(((design @ np.linalg.lstsq(design, y, rcond=None)[0] - y) ** 2).sum())
    full = heldout_psnr(model, views, ids)
    assert full["pixels_evaluated"] == full["pixels_planned"] == full["pixels_total"] == 2 * 48 * 32
    assert not full["sampled"] and full["stopped"] is None
    assert full["psnr"] == pytest.approx(psnr(err / (3 * 2 * 48 * 32)), abs=2e-3)
    assert full["psnr_exposure_matched"] == pytest.approx(psnr(matched / (3 * 2 * 48 * 32)), abs=2e-3)
    assert full["psnr_exposure_matched"] > full["psnr"]
    darker = RayBatches(scene, ids, "cpu")                             # photos taken at 0.7x the exposure
    darker.pixels = (darker.pixels.float() * 0.7).round().to(torch.uint8)
    dark = heldout_psnr(model, darker, ids)
    # matched, only what a gain cannot explain is left, and it is 0.7x as large
    assert dark["psnr_exposure_matched"] == pytest.approx(full["psnr_exposure_matched"] + 20 * np.log10(1 / 0.7), abs=0.3)
    assert describe(full) == "on 2 views (all 3,072 pixels)"

    none_left = heldout_psnr(model, views, ids, seconds=0.0)           # no time: the probe is the sample
    assert none_left["sampled"] and none_left["pixels_evaluated"] == none_left["pixels_planned"] == PROBE_RAYS
    assert abs(none_left["psnr"] - full["psnr"]) < 1.5                 # an estimate of the same error
    assert describe(none_left) == f"on 2 views (a random sample of {PROBE_RAYS} of their 3,072 pixels, to fit the time budget)"

    stop = threading.Event()
    stop.set()
    cut = heldout_psnr(model, views, ids, stop=stop)
    assert cut["stopped"] == "interrupted" and cut["pixels_evaluated"] == 0 and cut["psnr"] is None


@pytest.mark.slow
def test_budget_covers_the_heldout_evaluation_and_fit_json_records_it(tmp_path, capsys):
    make_scene(tmp_path / "scenes" / "s", "s", layout="room", n_views=6, width=160, height=120, seed=2, texture_size=16)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    # once-per-process imports outside the budget: every command's modules, torch's compiler (first optimizer)
    build_parser()
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    # 1024 samples per rendered ray: all held-out pixels take far longer than the finishing share
    assert main(["--workspace", str(tmp_path), "scene", "fit", "s", "--preset", "tiny", "--steps", "100000",
                 "--seconds", "8", *SMALL, "--set", "fit.finish_share=0.5", "--set", "fit.heldout_every=2",
                 "--set", "render.render_samples=1024", "--set", "fit.exposure=true", "--set", "fit.min_steps=1",
                 "--device", "cpu"]) == 0
    assert {sig: signal.getsignal(sig) for sig in handlers} == handlers    # the command's handlers are gone
    out = capsys.readouterr().out
    report = json.loads((tmp_path / "scenes" / "s" / "fit.json").read_text())
    assert report["status"] == "done" and 0 < report["steps"] < 100000
    assert report["budget"] == {"max_seconds": 8.0, "fit_seconds": 4.0, "finish_seconds": 4.0}
    held = report["heldout"]
    assert held["views"] == [0, 2, 4] and held["pixels_total"] == 3 * 160 * 120
    assert held["sampled"] and PROBE_RAYS <= held["pixels_planned"] < held["pixels_total"]
    assert held["pixels_evaluated"] == held["pixels_planned"] and held["stopped"] is None
    # planned to fit what the budget left it (only the probe when nothing was left)
    assert held["seconds_planned"] <= held["seconds_available"] or held["pixels_planned"] == PROBE_RAYS
    assert report["heldout_psnr"] == held["psnr"] is not None
    assert len(report["exposure"]["gain"]) == report["train_views"] == 3
    assert (f"held-out PSNR {held['psnr']:.2f} dB ({held['psnr_exposure_matched']:.2f} dB with each photo's exposure "
            f"matched) on 3 views (a random sample of {held['pixels_evaluated']:,} of their "
            f"{held['pixels_total']:,} pixels, to fit the time budget)") in out
    assert f"{report['steps']} steps" in out and "budget 8 s" in out
    ckpt = torch.load(checkpoint_path(tmp_path / "scenes" / "s"), weights_only=True)
    assert ckpt["steps"] == report["steps"]


def test_a_budget_spent_before_min_steps_leaves_the_fit_unfinished_and_resumable(tmp_path, capsys):
    root = tmp_path / "scenes" / "s"
    make_scene(root, "s", layout="room", n_views=6, width=48, height=32, seed=2, texture_size=16)
    # a budget the loading alone spends: the loop still takes its one step, then the budget ends it
    assert main(["--workspace", str(tmp_path), "scene", "fit", "s", "--preset", "tiny", "--steps", "30",
                 "--seconds", "0.001", *SMALL, "--device", "cpu"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]                 # after the progress bar's line
    assert "ended the fit at step 1, before fit.min_steps 20" in err and "--resume" in err, err
    report = json.loads((root / "nerf" / "candidate.json").read_text())
    assert report["status"] == "interrupted" and report["interrupted_during"] == "budget"
    assert report["steps"] == 1 and report["heldout_psnr"] is None
    assert not (root / "fit.json").exists() and not checkpoint_path(root).exists()   # nothing to render from
    # the job refuses it in one line and keeps it; a resume without a budget finishes it
    from nsf.job.scenes import ready_nerf
    from nsf.jobconfig import load_job
    job = load_job(resolve_preset("tiny", "job"), tmp_path, ["nerf.fit.max_seconds=0.001"])
    assert job.nerf.preset == "tiny"
    with pytest.raises(FactoryError, match=r"max_seconds 0.001 s ended its NeRF fit at step 2 \(at least 20"):
        ready_nerf("s", root, job.nerf, "cpu")                      # it resumed the fit: one more step
    assert "resuming it" in capsys.readouterr().out
    assert main(["--workspace", str(tmp_path), "scene", "fit", "s", "--resume", "--device", "cpu"]) == 0
    done = json.loads((root / "fit.json").read_text())
    assert done["status"] == "done" and done["steps"] == 30 and done["resumed_at"][-1] >= 1


def test_bad_steps_or_seconds_are_one_line_errors(tmp_path, capsys):
    make_scene(tmp_path / "scenes" / "s", "s", n_views=4, width=24, height=16, seed=2)
    for flag, value in (("--steps", "0"), ("--seconds", "-1"), ("--steps", "-3")):
        assert main(["--workspace", str(tmp_path), "scene", "fit", "s", "--preset", "tiny", flag, value]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and f"{flag} {value}" in err and "Error" not in err, err
    assert not checkpoint_path(tmp_path / "scenes" / "s").exists()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_mid_fit_keeps_a_usable_checkpoint(tmp_path, sig):
    make_scene(tmp_path / "scenes" / "s", "s", layout="room", n_views=4, width=48, height=32, seed=2, texture_size=16)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "nsf", "--workspace", str(tmp_path), "scene", "fit", "s",
                             "--preset", "tiny", "--steps", "100000", *SMALL, "--device", "cpu"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err = bytearray()
    reader = threading.Thread(target=lambda: [err.extend(chunk) for chunk in iter(lambda: proc.stderr.read1(4096), b"")],
                              daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:     # until the progress bar shows 5 steps
            steps = [int(n) for n in re.findall(rb"(\d+)/100000", bytes(err))]
            if steps and max(steps) >= 5:
                break
            time.sleep(0.1)
        assert proc.poll() is None, bytes(err).decode(errors="replace")[-2000:]
        proc.send_signal(sig)
        proc.wait(timeout=60)
        reader.join(10)
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = bytes(err).decode()
    assert proc.returncode == 130, text[-2000:]
    assert out == b""
    lines = [line for line in re.split(r"[\r\n]", text) if line.startswith("nsf")]
    root = tmp_path / "scenes" / "s"
    candidate = model_paths(root, "candidate")[0]                  # the scene's first fit, not finished
    assert len(lines) == 1 and str(candidate) in lines[0] and "--resume" in lines[0], text[-2000:]
    done = int(re.search(r"after (\d+) of 100000 steps", lines[0])[1])
    report = json.loads(model_paths(root, "candidate")[1].read_text())
    assert report["status"] == "interrupted" and report["interrupted_during"] == "fitting"
    assert report["steps"] == done >= 5 and report["heldout"] is None
    assert torch.load(candidate, weights_only=True)["steps"] == done and not checkpoint_path(root).exists()
    scene = Scene.load(root)
    f = scene.frames[0]
    rgb = NerfRenderer(*load_checkpoint(root, path=candidate)).render_views(torch.tensor(f.K[None], dtype=torch.float32),
                                       torch.tensor(f.cam_from_world[None], dtype=torch.float32), f.height, f.width)["rgb"]
    assert rgb.shape == (1, 32, 48, 3) and torch.isfinite(rgb).all() and 0 <= rgb.min() and rgb.max() <= 1


def test_a_cut_short_or_coarse_grid_refresh_only_adds_to_the_training_grid():
    grid = OccupancyGrid(OccupancyConfig(resolution=8, threshold=0.01, ema=0.5, cells_per_update=0.25))
    full = lambda g: torch.full((len(g),), 100.0)                     # noqa: E731
    ball = lambda g: torch.where(g.norm(dim=-1) < 0.5, 100.0, 0.0)     # noqa: E731
    grid.update(full, 0.01)                                            # training saw density everywhere
    assert grid.cells_per_second > 0 and grid.refresh_points(1e9) == REFRESH_POINTS_PER_SIDE
    assert grid.refresh_points(0.0) == 0
    corner = torch.tensor([[0.9, 0.9, 0.9]])
    fraction, done = grid.refresh(ball, 0.01, deadline=time.monotonic() - 1)   # past its deadline: one point
    assert done == 1 and fraction == 1.0 and grid.occupied(corner).all()
    fraction, done = grid.refresh(ball, 0.01)                          # the full lattice replaces the grid
    assert done == REFRESH_POINTS_PER_SIDE ** 3 and fraction < 0.2 and not grid.occupied(corner).any()
    stop = threading.Event()
    stop.set()
    before = grid.density.clone()
    assert grid.refresh(full, 0.01, stop=stop)[1] == 0 and torch.equal(grid.density, before)
