"""Every benchmark script imports and parses its command line (`--help`): they run by hand and in
run_all, not in the suite, so an import or argument error would otherwise surface only there."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parent.parent / "benchmarks").glob("*.py"))


@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.stem)
def test_benchmark_script_parses_its_arguments(script):
    run = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "usage:" in run.stdout


def test_run_all_runs_every_benchmark_but_the_soak():
    sys.path.insert(0, str(BENCHMARKS[0].parent))
    try:
        import run_all
    finally:
        sys.path.pop(0)
    names = [p.stem for p in run_all.scripts(None)]
    assert set(names) == {p.stem for p in BENCHMARKS} - {"run_all", "chaos"}
    assert names[:len(run_all.ORDER)] == list(run_all.ORDER)


def test_the_gpu_script_is_valid_bash_and_names_scripts_that_exist():
    script = BENCHMARKS[0].parent / "gpu.sh"
    check = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True, timeout=30)
    assert check.returncode == 0, check.stderr
    called = {p.name for p in BENCHMARKS if f"benchmarks/{p.name}" in script.read_text()}
    assert called == {"learner.py", "job.py"}
