"""`nsf run`'s progress and last line: steps and minutes against the budget that decides
(learner.steps or runtime.max_seconds, whichever runs out first), and why the job ended."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from conftest import sets
from nsf.cli import main
from nsf.job.progress import progress, summary_line
from nsf.job.stopping import stop_on_signals

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"
SMALL = ["synth.width=64", "synth.height=48", "synth.views=6", "nerf.fit.steps=20", "nerf.render.samples=16",
         "nerf.render.background=black", "buffer.capacity=16", "buffer.height=48", "buffer.width=64",
         "buffer.min_fill=4", "workers.triplets.min_ao_fraction=0.0", "workers.renderer=exact",
         "learner.crop=[48,64]", "learner.checkpoint_every=100000", "learner.image_every=0",
         "learner.augment.enabled=false", "runtime.status_every=1"]


def test_progress_names_the_budget_that_decides():
    # 780 steps in 9.4 of 12 minutes: 100000 steps would take far longer, the time budget decides
    timed = {"steps": 780, "target_steps": 100000, "trained_seconds": 564.0, "budget_seconds": 720.0}
    assert progress(timed) == "step 780, 9.4/12.0 min of the time budget"
    # 300 steps take about 2 minutes at this pace: the steps end first
    stepped = dict(timed, steps=150, target_steps=300, trained_seconds=60.0)
    assert progress(stepped) == "step 150/300, 1.0/12.0 min"
    assert progress(dict(stepped, budget_seconds=None)) == "step 150/300, 1.0 min"
    assert progress(dict(timed, steps=176, trained_seconds=720.5)) == "step 176, 12.0/12.0 min of the time budget"
    summary = {"stopped": True, "steps": 176, "target_steps": 100000, "reason": "interrupted by Ctrl-C",
               "learner": timed, "checkpoint": "c.pt", "buffer": "b", "ready": 3, "scenes": ["a"]}
    assert summary_line(summary).startswith("nsf run: stopped at step 176, 9.4/12.0 min of the time budget: "
                                            "interrupted by Ctrl-C; checkpoint c.pt")


def test_a_signal_says_which_it_was():
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 30
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGTERM)          # the first reason stays
    assert stop.reason == "interrupted by Ctrl-C"


@pytest.mark.slow
def test_a_time_budget_run_shows_minutes_and_why_it_stopped_and_a_spent_resume_says_so(tmp_path, capsys):
    ws = tmp_path / "ws"
    budget = [*SMALL, "learner.steps=100000", "runtime.max_seconds=4"]
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), *sets(budget)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("nsf run: ")]
    status = [line for line in lines if " | buffer " in line]
    assert status and all("/100000" not in line for line in status), lines
    assert any("/0.1 min of the time budget" in line for line in status), status
    last = lines[-1]
    assert last.startswith("nsf run: stopped at step ") and "/0.1 min of the time budget: the time budget " \
        "(runtime.max_seconds 4 s of training) is spent; checkpoint " in last, last
    steps = int(last.split("step ")[1].split(",")[0])

    assert main(["run", str(TINY), "--local", "--workspace", str(ws), "--resume", *sets(budget)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith(f"nsf run: stopped at step {steps}, ") and "min of the time budget: the time budget " \
        "(runtime.max_seconds 4 s of training) was spent before this run: raise runtime.max_seconds" in last, last

    more = [*SMALL, f"learner.steps={steps + 2}", "runtime.max_seconds=600"]
    assert main(["run", str(TINY), "--local", "--workspace", str(ws), "--resume", *sets(more)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith(f"nsf run: finished at step {steps + 2}/{steps + 2}, ") and \
        f"/10.0 min: learner.steps {steps + 2} reached; checkpoint" in last, last
