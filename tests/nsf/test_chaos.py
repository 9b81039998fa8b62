"""The chaos soak, short: benchmarks/chaos.py runs the job on a Ray head of its own for 2 minutes
while a worker, the learner and the hub are each SIGKILLed at least once; the job must carry on
through every kill and end cleanly, with nothing torn, failing validation or lost."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(3600)
def test_the_job_survives_a_kill_of_each_kind(tmp_path):
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "chaos.py"), "--minutes", "2", "--each-kind-once",
                          "--min-interval", "10", "--max-interval", "20", "--workspace", str(tmp_path / "ws")],
                         capture_output=True, text=True, timeout=3500, cwd=ROOT)
    log = (tmp_path / "ws" / "driver.log").read_text() if (tmp_path / "ws" / "driver.log").exists() else ""
    assert run.returncode == 0, run.stderr[-3000:] + log[-3000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert all(result["kills"][kind] >= 1 for kind in ("worker", "learner", "hub")), result
    assert result["restarts"]["worker"] >= result["kills"]["worker"], result
    assert result["restarts"]["hub"] >= result["kills"]["hub"], result
    assert result["restarts"]["learner"] >= result["kills"]["learner"], result
    assert all(r["unrecovered"] == 0 for r in result["recovery_s"].values()), result
    assert result["torn"] == 0 and result["failed_validation"] == 0 and result["uncommitted_invalid"] == 0, result
    assert result["samples_lost"] == 0 and result["lost_committed"] == 0, result
    assert result["step_went_back"] == [] and result["learner_steps"] >= result["newest_checkpoint_step"] > 0, result
    assert result["driver_alive_at_end"] and result["exit_code"] == 0, result + log[-3000:]
    assert "nsf run: stopped at step" in log
