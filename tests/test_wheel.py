"""The package installs: a wheel built from this checkout, installed into a fresh virtual
environment, resolves every shipped preset and runs `nsf` from another folder, with nothing of
the checkout on the path.

The fresh environment has no packages of its own but the wheel; a .pth file, written after the
install, puts this interpreter's site-packages after it for the dependencies (torch, zarr, ...).
Lines of a .pth only extend sys.path, so the editable install of the checkout that lives there
(a .pth plus an import finder) stays inactive. Nothing is downloaded: the wheel is built with
the setuptools installed here (--no-build-isolation) and installed --no-index --no-deps.
"""
from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "README.md", "common", "configs", "factory", "buffer", "learner", "nsf")
TIMEOUT_S = 900   # one step on a loaded 2-core machine; building and installing take seconds idle

# Run by the installed interpreter: where our packages come from, and every shipped preset
# resolved by name and loaded as the command that takes it loads it -> one JSON line.
RESOLVE = r"""
import json, sys
from typing import get_type_hints
import common, factory, buffer, learner, nsf
from nsf.config import CONFIG_DIR, load, read_yaml, resolve_preset
from nsf.jobconfig import JobConfig, WorkersConfig, load_job

job, workers = get_type_hints(JobConfig), get_type_hints(WorkersConfig)    # the sections' dataclasses
TYPES = {"nerf": job["nerf"], "train": job["learner"], "triplets": workers["triplets"]}
resolved = {}
for file in sorted(CONFIG_DIR.glob("*.yaml")):
    kind, _, name = file.stem.partition("-")
    path = resolve_preset(name, kind) if kind in (*TYPES, "job") else resolve_preset(file.stem)
    if kind == "job":
        load_job(path, "ws")
    elif kind in TYPES:
        load(TYPES[kind], path)
    else:
        read_yaml(path)
    resolved[file.stem] = str(path)
modules = [m.__file__ for m in (common, factory, buffer, learner, nsf)]
print(json.dumps({"modules": modules, "config_dir": str(CONFIG_DIR), "resolved": resolved,
                  "sys_path": sys.path}))
"""


def _run(argv: list, cwd: Path, env: dict, code: int = 0) -> subprocess.CompletedProcess:
    """Run argv in cwd; its exit status must be `code`."""
    out = subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert out.returncode == code, f"{argv}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


@pytest.mark.slow
def test_a_wheel_installed_without_the_checkout_resolves_every_preset_and_runs(tmp_path):
    src, wheels, venv, elsewhere = (tmp_path / d for d in ("src", "wheels", "venv", "elsewhere"))
    for name in SOURCES:                  # a copy: building in the checkout would write build/ into it
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(PYTHONNOUSERSITE="1", PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    elsewhere.mkdir()
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", wheels, src],
         tmp_path, env)
    (wheel,) = wheels.glob("ns_factory-*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp_path, env)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps", "--no-index", wheel],
         tmp_path, env)
    purelib = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                        elsewhere, env).stdout.strip())
    (purelib / "dependencies-of-the-test.pth").write_text("\n".join(site.getsitepackages()) + "\n")

    report = json.loads(_run([python, "-c", RESOLVE], elsewhere, env).stdout.splitlines()[-1])
    for file in report["modules"]:                       # every package from the wheel's install
        assert Path(file).is_relative_to(purelib) and not Path(file).is_relative_to(ROOT), file
    assert not any(p in (str(ROOT), "") for p in report["sys_path"][1:])
    assert Path(report["config_dir"]) == purelib / "configs"
    shipped = {p.stem for p in (ROOT / "configs").glob("*.yaml")}
    assert set(report["resolved"]) == shipped
    assert {"job-tiny", "job-demo", "job-real", "job-release", "job-procedural", "nerf-tiny", "nerf-cpu", "nerf-gpu", "train-tiny",
            "train-paper", "triplets-default", "demo-fast"} <= shipped
    assert all(Path(p).is_relative_to(purelib / "configs") for p in report["resolved"].values())

    nsf = venv / "bin" / "nsf"
    helped = _run([nsf, "run", "tiny", "--help"], elsewhere, env)
    assert "usage: nsf run" in helped.stdout and "job preset name" in helped.stdout
    # The tiny job's preset and the nerf / train / triplet presets it names, loaded by the CLI, up
    # to the preflight: a file where the buffer should be ends it before anything is made.
    (elsewhere / "notes.txt").write_text("not a buffer")
    refused = _run([nsf, "run", "tiny", "--local", "--workspace", "ws", "--set", "buffer.url=notes.txt"], elsewhere, env,
                   code=2)
    assert refused.stderr.strip() == ("nsf: error: buffer.url: notes.txt is a file, not a buffer: point the buffer "
                                      "at a new folder or an existing buffer")
    assert not (elsewhere / "ws" / "scenes").exists()
