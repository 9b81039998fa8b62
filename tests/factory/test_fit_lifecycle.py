"""A NeRF fit loses no work: a refit is a candidate that replaces the finished model only when
better or forced, an interrupted fit resumes exactly where it stopped (`nsf scene fit --resume`,
`nsf run`), `nsf run` uses the NeRF of its own preset and says which, and a fit on fewer than 3
training views is refused."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch

from factory.errors import FactoryError
from factory.nerf import NerfConfig, fit_scene, load_nerf, resume_fit
from factory.nerf.lifecycle import decide, finished, interrupted, model_paths, resume_path, write_report
from factory.nerf.report import FitReport, FitSummary
from factory.scenes.synth import make_scene
from nsf.cli import main
from nsf.commands.scene_fit import outcome_text
from nsf.commands.scene_list import scene_rows
from nsf.config import load, resolve_preset
from nsf.job.scenes import parse_entry, prepare_scene
from nsf.jobconfig import load_job

ROOT = Path(__file__).resolve().parents[2]
TINY_JOB = ROOT / "configs" / "job-tiny.yaml"
SMALL = ["fit.batch_rays=64", "fit.samples_per_batch=4096", "occupancy.warmup_steps=4", "occupancy.update_every=4",
         "fit.eval_every=0", "fit.min_steps=1"]   # min_steps: a loaded machine may step slowly


class StopAfter(threading.Event):
    """An Event that sets itself at its n+1-th look: the fit loop looks before and after each step."""

    def __init__(self, looks: int):
        super().__init__()
        self.looks = looks

    def is_set(self) -> bool:
        self.looks -= 1
        if self.looks < 0:
            self.set()
        return super().is_set()


def tiny(steps: int = 40, *extra: str) -> NerfConfig:
    return load(NerfConfig, resolve_preset("tiny", "nerf"), [("test", o) for o in [*SMALL, f"fit.steps={steps}", *extra]])


def scene(root: Path, views: int = 6) -> Path:
    make_scene(root, root.name, layout="room", n_views=views, width=48, height=32, seed=2, texture_size=16)
    return root


def files(root: Path, which: str = "model") -> tuple[bytes, bytes]:
    ckpt, report = model_paths(root, which)
    return ckpt.read_bytes(), report.read_bytes()


def test_a_resumed_fit_is_the_fit_never_interrupted(tmp_path):
    whole, cut = scene(tmp_path / "whole"), scene(tmp_path / "cut")
    straight = fit_scene(whole, tiny(), progress=False)
    stopped = fit_scene(cut, tiny(), progress=False, stop=StopAfter(30))
    assert stopped.status == "interrupted" and stopped.interrupted_during == "fitting"
    assert 0 < stopped.steps < 40 and resume_path(cut).is_file()
    assert finished(cut) is None and interrupted(cut).steps == stopped.steps   # no finished model yet
    with pytest.raises(FactoryError, match=r"interrupted fit \(preset tiny, \d+ of 40 steps.*--resume"):
        load_nerf(cut)                                                # renderers get only finished models
    done = resume_fit(cut, progress=False)
    assert done.status == "done" and done.steps == 40 and done.resumed_at == [stopped.steps]
    assert done.outcome == "first" and not resume_path(cut).exists() and finished(cut).steps == 40
    # weights, Adam's moments, the generator and the rays per step went on as they were: the same model
    a = torch.load(model_paths(whole, "model")[0], weights_only=True)["state"]
    b = torch.load(model_paths(cut, "model")[0], weights_only=True)["state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert done.heldout_psnr == straight.heldout_psnr
    assert [r["train_psnr"] for r in done.psnr_curve] == [r["train_psnr"] for r in straight.psnr_curve]


def test_an_interrupted_or_worse_refit_keeps_the_finished_model(tmp_path):
    root = scene(tmp_path / "s")
    first = fit_scene(root, tiny(), progress=False)
    assert first.outcome == "first" and first.compared_with is None
    kept = files(root)
    version = load_nerf(root).version
    cut = fit_scene(root, tiny(), progress=False, stop=StopAfter(20))  # the same fit again, cut short
    assert cut.status == "interrupted" and files(root) == kept and load_nerf(root).version == version
    row = scene_rows(tmp_path)[0]
    assert row["nerf"] == {"status": "done", "preset": "tiny", "steps": 40, "target_steps": 40,
                           "psnr": first.heldout_psnr}
    assert row["candidate"]["status"] == "interrupted" and row["candidate"]["steps"] == cut.steps
    again = resume_fit(root, progress=False)                          # the same fit, finished: not better
    assert again.outcome == "kept" and again.heldout_psnr == first.heldout_psnr
    assert again.compared_with == FitSummary("tiny", "done", 40, first.heldout_psnr, first.heldout_views)
    assert files(root) == kept and not resume_path(root).exists()
    assert json.loads(model_paths(root, "candidate")[1].read_text())["outcome"] == "kept"
    forced = fit_scene(root, tiny(8), progress=False, force=True)
    assert forced.outcome == "forced" and finished(root).steps == 8
    assert files(root, "previous") == kept                            # the replaced model is kept


def _wait_for_steps(proc, err: bytearray, target: str, at_least: int = 3, timeout: float = 180) -> None:
    """Until the progress output shows `at_least` steps of the fit to `target` steps."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        steps = [int(n) for n in re.findall(rb"(\d+)/" + target.encode(), bytes(err))]
        if steps and max(steps) >= at_least:
            return
        time.sleep(0.1)
    raise AssertionError(bytes(err).decode(errors="replace")[-2000:])


def _interrupt(argv: list[str], cwd: Path, target: str) -> tuple[int, str, str]:
    """Run `nsf ARGV` in a fresh process, SIGINT it once its fit has done a few steps -> (exit
    status, stdout, stderr)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", NSF_PROGRESS_SECONDS="0",
               PYTHONPATH=os.pathsep.join([str(cwd), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "nsf", *argv], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err = bytearray()
    reader = threading.Thread(target=lambda: [err.extend(c) for c in iter(lambda: proc.stderr.read1(4096), b"")],
                              daemon=True)
    reader.start()
    try:
        _wait_for_steps(proc, err, target)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        reader.join(10)
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out.decode(errors="replace"), bytes(err).decode(errors="replace")


@pytest.mark.slow
def test_ctrl_c_on_a_refit_keeps_the_finished_model_and_resume_finishes_it(tmp_path, capsys):
    ws = tmp_path / "ws"
    root = scene(ws / "scenes" / "s")
    fit_scene(root, tiny(), progress=False)
    kept = files(root)
    sets = [a for o in SMALL for a in ("--set", o)]
    code, out, err = _interrupt(["--workspace", str(ws), "scene", "fit", "s", "--preset", "tiny", "--steps", "100000",
                                 *sets, "--device", "cpu"], ROOT, "100000")
    assert code == 130, err[-2000:]
    lines = [line for line in re.split(r"[\r\n]", err) if line.startswith("nsf")]
    candidate = model_paths(root, "candidate")[0]
    assert len(lines) == 1 and str(candidate) in lines[0] and "nsf scene fit s --resume" in lines[0], err[-2000:]
    done = int(re.search(r"after (\d+) of 100000 steps", lines[0])[1])
    assert files(root) == kept and interrupted(root).steps == done    # the finished model untouched
    assert main(["--workspace", str(ws), "scene", "list"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1].split()[5:9] == ["tiny", "40", "done;", "refit"], table
    assert f"interrupted at {done}/100000" in table[1]

    assert main(["--workspace", str(ws), "scene", "fit", "s", "--resume", "--preset", "tiny"]) == 2
    assert capsys.readouterr().err.strip() == ("nsf: error: --resume continues the interrupted fit with its own "
                                               "settings; drop --preset (or fit afresh without --resume)")
    assert main(["--workspace", str(ws), "scene", "fit", "s", "--resume", "--seconds", "3", "--device", "cpu"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert f"resumed at step {done}" in line and "budget 3 s" in line
    assert ("kept the finished model (preset tiny, 40 steps" in line) or ("replaced the finished model" in line), line
    report = json.loads(model_paths(root, "model" if "replaced" in line else "candidate")[1].read_text())
    assert report["status"] == "done" and report["resumed_at"] == [done] and done < report["steps"] < 100000
    assert not resume_path(root).exists()
    assert main(["--workspace", str(ws), "scene", "fit", "s", "--resume"]) == 2     # nothing left to resume
    err = capsys.readouterr().err.strip()
    assert err.startswith("nsf: error: scene 's': no interrupted fit to resume") and "\n" not in err


def job(ws: Path, *overrides: str):
    return load_job(TINY_JOB, ws, ["scenes=[s]", "nerf.preset=tiny", *(f"nerf.{o}" for o in SMALL),
                                   "nerf.fit.steps=40", *overrides])


def test_a_job_resumes_its_presets_interrupted_fit_and_replaces_another_presets_model(tmp_path, capsys):
    ws = tmp_path / "ws"
    root = scene(ws / "scenes" / "s")
    cut = fit_scene(root, tiny(), progress=False, stop=StopAfter(20))
    prepare_scene(parse_entry("s"), ws, job(ws), device="cpu")        # its interrupted fit: resumed, not used
    out = capsys.readouterr().out
    assert f"nsf: scene 's' has an interrupted NeRF fit: resuming it (preset tiny, {cut.steps} of 40 steps" in out
    assert re.search(r"nsf: fitted scene 's' in [\d.]+ s; it uses that NeRF: preset tiny, 40 steps, held-out "
                     r"[\d.]+ dB \(done\)", out), out
    tiny_model = files(root)
    assert finished(root).resumed_at == [cut.steps]

    prepare_scene(parse_entry("s"), ws, job(ws), device="cpu")        # a finished model of the job's preset
    assert re.fullmatch(r"nsf: scene 's' uses its NeRF: preset tiny, 40 steps, held-out [\d.]+ dB \(done\)\n",
                        capsys.readouterr().out)
    assert files(root) == tiny_model
    prepare_scene(parse_entry("s"), ws, job(ws, "nerf.fit.steps=60"), device="cpu")   # fitted for other steps
    assert re.fullmatch(r"nsf: scene 's' uses its NeRF: preset tiny, 40 steps, held-out [\d.]+ dB \(done\); it was "
                        r"fitted for 40 steps, the job asks for 60: `nsf scene fit s --preset tiny --steps 60` fits "
                        r"them \(the better held-out PSNR stays\)\n", capsys.readouterr().out)
    assert files(root) == tiny_model

    cpu = job(ws, "nerf.preset=cpu", "nerf.encoder.resolution=32", "nerf.fit.grow_from=0", "nerf.fit.steps=4")
    prepare_scene(parse_entry("s"), ws, cpu, device="cpu")             # another preset's model: refitted
    out = capsys.readouterr().out
    assert ("nsf: scene 's' has a NeRF of preset tiny, not the job's: fitting it now (preset cpu, 4 steps); "
            "the tiny model will be kept as nerf/previous.pt") in out
    assert finished(root).preset == "cpu" and finished(root).outcome == "forced"
    assert files(root, "previous") == tiny_model


@pytest.mark.slow
def test_ctrl_c_while_a_job_fits_a_nerf_keeps_the_steps(tmp_path):
    ws = tmp_path / "ws"
    sets = [a for o in ["scenes=[synth:s:room]", "synth.width=48", "synth.height=32", "synth.views=6",
                        "nerf.preset=tiny", "nerf.fit.steps=100000", *(f"nerf.{o}" for o in SMALL)]
            for a in ("--set", o)]
    code, out, err = _interrupt(["run", str(TINY_JOB), "--local", "--workspace", str(ws), *sets], ROOT, "100000")
    root = ws / "scenes" / "s"
    assert code == 130, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"nsf: interrupted while fitting scene 's': kept its (\d+) of 100000 steps in "
                        rf"{re.escape(str(model_paths(root, 'candidate')[0]))}; `nsf run` again or "
                        rf"`nsf scene fit s --resume` continues the fit", last), err[-2000:]
    steps = int(re.search(r"kept its (\d+)", last)[1])
    assert steps >= 3 and interrupted(root).steps == steps and finished(root) is None
    assert torch.load(model_paths(root, "candidate")[0], weights_only=True)["steps"] == steps


def test_a_fit_on_fewer_than_3_training_views_is_refused(tmp_path, capsys):
    ws = tmp_path / "ws"
    scene(ws / "scenes" / "few", views=3)                             # 1 held out (heldout_every 8), 2 to train on
    argv = ["--workspace", str(ws), "scene", "fit", "few", "--preset", "tiny", "--steps", "4",
            *(a for o in SMALL for a in ("--set", o)), "--device", "cpu"]
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "nsf: error: scene 'few': 3 images, 1 held out (fit.heldout_every=8), 2 to train on; a NeRF needs at least 3 "
        "training views: add images, or train on all of them with --set fit.heldout_every=0 (no held-out PSNR)\n")
    assert not (ws / "scenes" / "few" / "nerf").exists()
    assert main([*argv, "--set", "fit.heldout_every=0"]) == 0          # the fix the line names
    assert finished(ws / "scenes" / "few").train_views == 3


def test_a_settle_killed_between_its_moves_is_completed_by_the_next_read(tmp_path):
    root, other = scene(tmp_path / "s"), scene(tmp_path / "other")
    fit_scene(root, tiny(), progress=False)
    fit_scene(other, tiny(8), progress=False)                          # the candidate that wins, fitted elsewhere
    new_ckpt, new_report = model_paths(other, "model")
    ckpt, report = model_paths(root, "candidate")
    ckpt.write_bytes(new_ckpt.read_bytes())                            # settle's first write: candidate.json with its outcome
    write_report(report, replace(FitReport.from_json(json.loads(new_report.read_text())), outcome="forced"))
    resume_path(root).write_bytes(b"stale")
    kept = files(root)
    model_ckpt, _ = model_paths(root, "model")
    prev_ckpt, prev_report = model_paths(root, "previous")
    os.link(model_ckpt, prev_ckpt)                                     # (a) the finished model copied to previous.*
    os.link(model_paths(root, "model")[1], prev_report)
    os.replace(ckpt, model_ckpt)                                       # (b) ... and the kill comes here
    done = finished(root)                                              # completes (c) and (d)
    assert done.steps == 8 and done.outcome == "forced"
    assert torch.load(model_ckpt, weights_only=True)["steps"] == 8
    assert load_nerf(root).version == load_nerf(other).version
    assert not report.exists() and not resume_path(root).exists() and files(root, "previous") == kept


def test_settle_keeps_the_finished_model_in_place_and_a_copy_as_previous(tmp_path):
    root = scene(tmp_path / "s")
    fit_scene(root, tiny(8), progress=False)
    kept = files(root)
    forced = fit_scene(root, tiny(), progress=False, force=True)
    assert forced.outcome == "forced" and files(root, "previous") == kept
    assert finished(root).steps == 40 and not model_paths(root, "candidate")[0].exists()


def test_psnrs_of_different_held_out_views_do_not_compare():
    old = FitSummary("tiny", "done", 40, heldout_psnr=20.0, heldout_views=[0, 8])
    assert decide(replace(old, heldout_psnr=25.0), old, False) == "better"
    assert decide(replace(old, heldout_psnr=25.0, heldout_views=[0, 4, 8]), old, False) == "kept"
    assert decide(replace(old, heldout_psnr=25.0, heldout_views=[0, 4, 8]), old, True) == "forced"
    blank = FitReport(**{f.name: None for f in fields(FitReport)})
    report = replace(blank, outcome="kept", heldout_psnr=25.0, heldout_views=[0, 4, 8], compared_with=old)
    assert "held out different views" in outcome_text(report, Path("s"))


def test_a_resume_on_another_device_reseeds_its_generator(tmp_path):
    root = scene(tmp_path / "s")
    fit_scene(root, tiny(), progress=False, stop=StopAfter(20))
    state = torch.load(resume_path(root), weights_only=True)
    assert state["device"] == "cpu"
    torch.save({**state, "device": "cuda", "generator": torch.zeros(16, dtype=torch.uint8)}, resume_path(root))
    done = resume_fit(root, progress=False)                           # a CUDA generator's state does not fit a CPU one
    assert done.status == "done" and done.steps == 40


def test_a_budgeted_resume_refreshes_the_grid_at_the_rate_measured_before(tmp_path):
    root = scene(tmp_path / "s")
    cut = fit_scene(root, tiny(41), progress=False, stop=StopAfter(80))   # two looks a step: 40 steps
    assert cut.steps == 40 and torch.load(resume_path(root), weights_only=True)["cells_per_second"] > 0
    done = resume_fit(root, 120.0, progress=False)                    # step 41 updates no grid (update_every 4)
    assert done.status == "done" and done.grid_refresh["points_per_side"] > 0


def test_a_model_an_older_version_left_unfinished_is_not_rendered_and_a_job_refits_it(tmp_path, capsys):
    ws = tmp_path / "ws"
    root = scene(ws / "scenes" / "s")
    fit_scene(root, tiny(8), progress=False)
    _, report = model_paths(root, "model")
    write_report(report, replace(FitReport.from_json(json.loads(report.read_text())), status="interrupted",
                                 outcome=None))
    with pytest.raises(FactoryError, match=r"its NeRF is an unfinished fit from an older version; refit it with "
                                           r"`nsf scene fit s`"):
        load_nerf(root)
    prepare_scene(parse_entry("s"), ws, job(ws), device="cpu")
    assert "nsf: scene 's' has no NeRF: fitting it now" in capsys.readouterr().out
    assert finished(root).steps == 40 and load_nerf(root).version
