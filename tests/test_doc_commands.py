"""Every command the documentation shows runs: the ```bash blocks of models/README.md (the shipped
model's card) and the README's "A tour of the command line" block, in their order, in one
scratch folder with the default workspace (./nsf-workspace), each as its own `nsf` process.

Commands run as written, except where SUBSTITUTIONS says otherwise: placeholders (`~/captures/desk`,
`left.png`, `/shared/buffers`) get real inputs made here, long jobs get `--set` overrides that
make them tiny, and commands that need a Ray cluster are skipped with the reason (their own tests
cover them). A documented command without an entry fails the test, and so does an entry no
document shows any more: docs and test stay in step. The scratch folder links `configs/` of
this checkout and `../shared/data` (the shared data), so relative paths read as they do from
the repository root; commands on shared data are skipped (failed under NSF_REQUIRE_DATA=1)
without it.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import pytest
from skimage.data import stereo_motorcycle

from conftest import DATA, REAL_SMALL, ROOT, require_data, sets

DOCS = {"models/README.md": None, "README.md": "## A tour of the command line"}
COMMAND_TIMEOUT_S = 1800  # one command on a loaded 2-core machine; the tiny jobs take a minute or two


@dataclass(frozen=True)
class Run:
    """How the test runs one documented command."""

    replace: tuple[tuple[str, str], ...] = ()   # (documented text, text run instead)
    add: tuple[str, ...] = ()                   # arguments appended
    makes: tuple[str, ...] = ()                 # files (relative to the scratch folder) it must write
    why: str = ""                               # the reason for any substitution


@dataclass(frozen=True)
class Skip:
    why: str


# The tour's two tiny jobs: small synthetic scenes, NeRFs of a few steps, 4 learner steps.
TINY_JOB = ["synth.width=64", "synth.height=48", "synth.views=6", "nerf.fit.steps=20", "nerf.render.samples=16",
            "buffer.capacity=16", "buffer.height=48", "buffer.width=64", "buffer.min_fill=4",
            "workers.triplets.min_ao_fraction=0.0", "learner.crop=[48,64]", "learner.steps=4",
            "learner.checkpoint_every=2", "learner.image_every=0", "runtime.status_every=2"]
LEGACY = "middlebury-legacy:../shared/data/stereo/middlebury-2001-2006/manifest.json"
RAY = "needs a Ray cluster and a running job (HOST:PORT); tests/nsf/test_job_ray.py runs these paths"

SUBSTITUTIONS: dict[str, Run | Skip] = {
    # models/README.md
    "nsf eval --model ns-tiny --dataset motorcycle": Run(),
    "nsf predict --model ns-tiny left.png right.png --out d.pfm --vis d.png":
        Run(makes=("d.pfm", "d.png"), why="left.png / right.png: the Motorcycle pair, written here"),
    "nsf export --model ns-tiny --format onnx --out ns-tiny.onnx --size 640x480": Run(makes=("ns-tiny.onnx",)),
    "nsf eval --model ns-tiny --dataset motorcycle --scale 0.5": Run(),
    f"nsf eval --model ns-tiny --dataset {LEGACY} --scale 0.5": Run(add=("--limit", "2"), why="2 of the 35 pairs"),
    "nsf eval --model ns-tiny --dataset middlebury:../shared/data/stereo/middlebury-2014-teddy-H --scale 1": Run(),
    # README.md, the tour
    "nsf synth room --layout room --views 12": Run(add=("--size", "160x120", "--supersample", "1"),
                                                   why="a smaller scene"),
    "nsf scene add ~/captures/desk --name desk": Run(replace=(("~/captures/desk", "nsf-workspace/scenes/room/images"),),
                                                     why="the capture: the images of the scene synth made"),
    "nsf scene list": Run(),
    "nsf scene fit desk --preset cpu [--seconds 300]": Run(replace=(("[--seconds 300]", "--steps 20"),),
                                                           makes=("nsf-workspace/scenes/desk/nerf/model.pt",),
                                                           why="20 steps"),
    "nsf scene render desk --out triplets/ --count 500":
        Run(replace=(("500", "2"),), add=(*sets(["height=48", "width=64", "disparity_range=[2,8]"]),),
            makes=("triplets/index.csv",), why="2 small triplets"),
    "nsf run configs/job-tiny.yaml --local": Run(add=(*sets(TINY_JOB),), makes=("nsf-workspace/buffers/tiny",),
                                                 why="a tiny job"),
    "nsf run configs/job-tiny.yaml": Skip(RAY),
    "nsf attach synth:kitchen:objects --address HOST:PORT": Skip(RAY),
    "nsf stats --address HOST:PORT --watch": Skip(RAY),
    "nsf stats nsf-workspace/buffers/tiny --plot stats.png": Run(makes=("stats.png",)),
    "nsf buffer verify nsf-workspace/buffers/tiny": Run(),
    "nsf buffer check /shared/buffers --writers 4": Run(replace=(("/shared/buffers", "shared-buffers"),
                                                                 ("--writers 4", "--writers 2")),
                                                        why="a store in the scratch folder, 2 writers (2 cores)"),
    "nsf train configs/train-tiny.yaml --buffer nsf-workspace/buffers/tiny":
        Run(add=("--run", "trained", "--steps", "2"), makes=("nsf-workspace/runs/trained",),
            why="2 steps, beside the job's run"),
    "nsf train configs/train-tiny.yaml --describe": Run(),
    f"nsf eval --model nsf-workspace/runs/tiny --dataset {LEGACY}":
        Run(add=("--limit", "2", "--json", "ours.json"), makes=("ours.json",),
            why="2 pairs; ours.json for the --compare below"),
    "nsf eval --method sgbm --dataset motorcycle --json sgbm.json": Run(makes=("sgbm.json",)),
    "nsf eval --compare sgbm.json ours.json": Run(),
    "nsf eval --method sgbm --dataset motorcycle --scale 0.5": Run(),
    "nsf eval --model tiny --dataset render:triplets/": Run(),
    "nsf predict --model tiny left.png right.png --out d.pfm --vis d.png": Run(makes=("d.pfm", "d.png")),
    "nsf export --model nsf-workspace/runs/tiny/checkpoints/step_0000300.pt --format onnx --out model.onnx "
    "--size 768x384": Run(replace=(("step_0000300.pt", "step_0000004.pt"),), makes=("model.onnx",),
                          why="the tiny job's last checkpoint"),
    "nsf export --model tiny --format weights --out my-model.pt": Run(makes=("my-model.pt",)),
    "nsf run configs/job-real.yaml --local": Run(add=(*sets(REAL_SMALL),), makes=("nsf-workspace/runs/real",),
                                                 why="conftest's REAL_SMALL: two captures, tiny NeRFs, 3 steps"),
}


def _blocks(text: str) -> list[str]:
    """The bodies of the ```bash blocks of a Markdown text."""
    return re.findall(r"^```bash\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def documented_commands() -> list[tuple[str, str]]:
    """(document, command) for every `nsf` line of DOCS' blocks, comments cut, in document order."""
    found = []
    for doc, heading in DOCS.items():
        text = (ROOT / doc).read_text()
        if heading is not None:
            start = text.index(f"\n{heading}\n")
            text = text[start:text.index("\n## ", start + 1)]
        for block in _blocks(text):
            for line in block.splitlines():
                command = " ".join(re.split(r"\s#\s", line)[0].split())
                if command.startswith("nsf "):
                    found.append((doc, command))
    return found


def _motorcycle_pair(folder: Path) -> None:
    """left.png / right.png: the real Motorcycle pair at half size."""
    left, right, _ = stereo_motorcycle()
    for name, image in (("left.png", left), ("right.png", right)):
        half = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(folder / name), half[:, :, ::-1])


def test_every_documented_command_has_an_entry():
    commands = [c for _, c in documented_commands()]
    assert len(commands) > 20 and len(set(commands)) == len(commands) - 1   # one eval line is in both
    missing = [c for c in commands if c not in SUBSTITUTIONS]
    stale = [c for c in SUBSTITUTIONS if c not in commands]
    assert not missing, f"documented commands without an entry in SUBSTITUTIONS: {missing}"
    assert not stale, f"SUBSTITUTIONS entries no document shows: {stale}"


@pytest.mark.slow
def test_documented_commands_run(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    (work / "configs").symlink_to(ROOT / "configs")
    (tmp_path / "shared").mkdir()
    if DATA.exists():
        (tmp_path / "shared" / "data").symlink_to(DATA)
    _motorcycle_pair(work)
    (work / "shared-buffers").mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NSF_WORKSPACE": "nsf-workspace"}
    ran = set()
    for doc, command in documented_commands():
        if command in ran:
            continue
        ran.add(command)
        entry = SUBSTITUTIONS[command]
        if isinstance(entry, Skip):
            continue
        if "../shared/data" in command:
            require_data()
        line = command
        for old, new in entry.replace:
            assert old in line, (command, old)
            line = line.replace(old, new)
        for path in entry.makes:                       # a file an earlier command wrote does not count
            if (work / path).is_file():
                (work / path).unlink()
        argv = [sys.executable, "-m", "nsf", *shlex.split(line)[1:], *entry.add]
        done = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
        report = f"{doc}: `{command}` ran as `{shlex.join(argv[2:])}` -> exit {done.returncode}\n{done.stderr[-3000:]}"
        assert done.returncode == 0, report
        assert "Traceback" not in done.stderr, report
        for path in entry.makes:
            assert (work / path).exists(), f"{report}\nmissing {path}"
    assert not [p.name for p in work.iterdir() if p.name.endswith(".partial")]
