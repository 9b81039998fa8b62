"""--threads: every compute verb sets torch's (and OpenCV's) thread count in its own process,
by default to the cores the process may use; Ray actors from the CPUs they reserved."""
from __future__ import annotations

import os
import subprocess
import sys

import cv2
import pytest
import torch

from nsf.cli import COMMANDS, THREADED, main
from nsf.threads import actor_threads, available_cores, default_threads

# The cheapest invocation of each threaded verb: it starts, then refuses its input (exit 2).
REFUSED = {
    "scene fit": ["scene", "fit", "no-such-scene"],
    "scene render": ["scene", "render", "no-such-scene", "--out", "out", "--count", "0"],
    "run": ["run", "no-such-job.yaml", "--local"],
    "attach": ["attach", "synth:x", "--workers", "0"],
    "train": ["train", "tiny", "--buffer", "no-such-buffer"],
    "eval": ["eval", "--method", "sgbm"],
    "predict": ["predict", "--model", "no-such.pt", "l.png", "r.png", "--out", "d.pfm"],
    "export": ["export", "--model", "no-such.pt", "--format", "onnx", "--out", "m.onnx"],
    "demo": ["demo", "--minutes", "-1"],
}


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads(), cv2.getNumThreads()
    yield
    torch.set_num_threads(before[0])
    cv2.setNumThreads(before[1])


def test_the_compute_verbs_take_threads(capsys):
    assert set(REFUSED) == THREADED and THREADED <= {verb for verb, _ in COMMANDS}
    for verb, _ in COMMANDS:
        with pytest.raises(SystemExit):
            main([*verb.split(), "--help"])
        assert ("--threads N" in capsys.readouterr().out) == (verb in THREADED), verb


@pytest.mark.parametrize("verb", sorted(REFUSED))
def test_threads_reach_torch_in_the_verbs_process(verb, tmp_path, restore_threads, capsys):
    for n in (3, 1):
        assert main([*REFUSED[verb], "--threads", str(n), "--workspace", str(tmp_path)]) == 2
        assert (torch.get_num_threads(), cv2.getNumThreads()) == (n, n), verb
    assert "nsf: error:" in capsys.readouterr().err


def test_default_follows_omp_num_threads_else_the_idle_cores(monkeypatch, restore_threads):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    monkeypatch.setattr(os, "getloadavg", lambda: (5.0, 5.0, 5.0))
    assert default_threads() == 3                                   # the user's choice, whatever the load
    assert main(["train", "tiny", "--buffer", "no-such-buffer"]) == 2 and torch.get_num_threads() == 3
    monkeypatch.delenv("OMP_NUM_THREADS")
    cores = available_cores()
    assert cores == len(os.sched_getaffinity(0))
    for load, threads in ((0.0, cores), (0.4, cores), (0.6, max(1, cores - 1)), (cores + 3.0, 1)):
        monkeypatch.setattr(os, "getloadavg", lambda load=load: (load, 0.0, 0.0))
        assert default_threads() == threads, load
        assert main(["train", "tiny", "--buffer", "no-such-buffer"]) == 2
        assert torch.get_num_threads() == threads, load


def test_default_is_the_cores_the_process_may_use(tmp_path):
    """A process pinned to one core after torch chose its own default (one per core) uses one."""
    script = ("import os, torch\n"
              "from nsf.cli import main\n"
              "torch.get_num_threads()\n"
              "os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})\n"
              "main(['train', 'tiny', '--buffer', 'no-such-buffer'])\n"
              "print(torch.get_num_threads())\n")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "NSF_TORCH_THREADS")}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "1"


@pytest.mark.parametrize("num_cpus,threads", [(0, 1), (0.5, 1), (1, 1), (1.5, 1), (2, 2), (3.9, 3), (8, 8)])
def test_a_ray_actor_uses_the_cpus_it_reserved(num_cpus, threads):
    assert actor_threads(num_cpus) == threads
