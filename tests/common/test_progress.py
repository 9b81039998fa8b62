"""Progress a person can read: a bar on a terminal, plain flushed lines in a log (common/progress.py),
against the budget that decides; SfM's stages as it goes; `nsf stats --watch` to a file."""
from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.errors import UserError

ROOT = Path(__file__).resolve().parents[2]


class Terminal(io.StringIO):
    """A stream that says it is a terminal, as a console does."""

    def isatty(self) -> bool:
        return True


def _nsf(*args: str) -> list[str]:
    return [sys.executable, "-m", "nsf", *args]


def test_a_terminal_gets_a_bar_and_a_log_plain_lines_at_the_interval():
    from common.progress import Progress
    tty = Terminal()
    with Progress("synth room", 5, "view", stream=tty, interval=0) as shown:
        for _ in range(5):
            shown.update(rejected=0)
    assert "\r" in tty.getvalue() and "5/5" in tty.getvalue()

    log = io.StringIO()
    with Progress("synth room", 5, "view", stream=log, interval=0) as shown:
        for _ in range(5):
            shown.update(rejected=0)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines == [f"synth room: {20 * k}% view {k}/5, 0 s, rejected=0" for k in range(1, 6)]  # the last not twice

    quiet = io.StringIO()
    for _ in Progress("eval sgbm", 40, "img", stream=quiet, interval=3600).iterate(range(40)):
        pass
    assert quiet.getvalue().splitlines() == ["eval sgbm: 100% img 40/40, 0 s"]    # only the last line

    off = io.StringIO()
    with Progress("x", 3, stream=off, enabled=False) as shown:
        shown.update()
        shown.note("a stage")
    assert off.getvalue() == ""


def test_the_share_shown_is_that_of_the_budget_that_decides():
    from common.progress import Progress
    log = io.StringIO()
    shown = Progress("train", 1000, "step", seconds=60, spent=0.0, stream=log, interval=0)
    shown.update(100, spent=30.0)          # 10 % of the steps, half the seconds: the seconds decide
    shown.update(800, spent=36.0)          # 90 % of the steps, 60 % of the seconds: the steps decide
    shown.close()
    assert log.getvalue().splitlines() == ["train: 50% step 100/1000, 30/60 s", "train: 90% step 900/1000, 36/60 s"]
    tty = Terminal()
    shown = Progress("fit room", 1500, "step", seconds=600, spent=450.0, stream=tty)
    shown.update(30, spent=540.0, psnr="18.20")
    shown.close()
    assert "90%" in tty.getvalue() and "step 30/1500, 9.0/10.0 min, psnr=18.20" in tty.getvalue()

    held = io.StringIO()
    with Progress("held-out PSNR", 4_000_000, "px", scale=True, stream=held, interval=0) as shown:
        shown.update(1_500_000, total=3_000_000)      # re-planned to what fits in the time left
    assert held.getvalue().splitlines() == ["held-out PSNR: 50% px 1.5M/3.0M, 0 s"]


def test_the_interval_comes_from_the_environment(monkeypatch):
    from common.progress import Progress, default_interval
    monkeypatch.setenv("NSF_PROGRESS_SECONDS", "2.5")
    assert default_interval() == 2.5
    monkeypatch.setenv("NSF_PROGRESS_SECONDS", "soon")
    with pytest.raises(UserError, match="NSF_PROGRESS_SECONDS=soon"):
        Progress("x")


def test_sfm_prints_its_stages_and_each_registered_image(tmp_path, monkeypatch, capsys):
    from factory.scenes.capture import pose_image_folder
    from factory.scenes.synth import make_scene
    exact = make_scene(tmp_path / "synth", "synth", layout="room", n_views=8, width=160, height=120, seed=0,
                       progress=False)
    monkeypatch.setenv("NSF_PROGRESS_SECONDS", "0")       # a line per update
    scene, _ = pose_image_folder(exact.root / "images", tmp_path / "sfm", "sfm", tmp_path / "work")
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    starts = [i for i, line in enumerate(lines) if line.endswith(" ...")]
    assert [lines[i] for i in starts] == ["SfM: features (8 images) ...", "SfM: matching (28 pairs) ...",
                                          "SfM: mapping (8 images) ..."]
    assert re.fullmatch(r"SfM: features: 100% image 8/8, \d+ s, keypoints=\d+", lines[starts[0] + 1])
    assert re.fullmatch(r"SfM: matching: \d+% pair \d+/28, \d+ s, verified=\d+", lines[starts[1] + 1])
    registered = [int(m.group(1)) for line in lines[starts[2]:]
                  if (m := re.fullmatch(r"SfM: mapping: \d+% image (\d+)/8, \d+ s", line))]
    # the initial pair, then one line per image as COLMAP registers it
    assert registered[0] == 2 and registered == sorted(registered) and len(set(registered)) >= 4
    assert registered[-1] == scene.sfm["registered"] == 8


@pytest.mark.slow
def test_a_fit_redirected_to_a_file_prints_plain_lines_with_psnr_against_its_seconds(tmp_path):
    ws = tmp_path / "ws"
    env = {**os.environ, "NSF_PROGRESS_SECONDS": "1"}
    log = tmp_path / "fit.log"
    with log.open("w") as out:
        subprocess.run(_nsf("--workspace", str(ws), "synth", "room", "--layout", "room", "--views", "8",
                            "--size", "64x48"), stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT,
                       check=True, timeout=600)
        subprocess.run(_nsf("--workspace", str(ws), "scene", "fit", "room", "--preset", "tiny", "--seconds", "30",
                            "--set", "fit.min_steps=1"),
                       stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT, check=True, timeout=600)
    text = log.read_text()
    assert "\r" not in text and len(text) < 8_000
    assert re.search(r"^synth room: 100% view 8/8, \d+ s$", text, re.M)
    # 90 % of 30 s is the fitting's (fit.finish_share 10 % left for the finish): its lines count up to it.
    # The budget counts from the command's start: at load 12 its setup alone took 14 s, so 30, not 12
    fit = re.findall(r"^fit room: (\d+)% step \d+/\d+, (\d+)/27 s, psnr=\d+\.\d\d, loss=", text, re.M)
    assert len(fit) >= 2, text                        # as it goes, not only at the end
    assert int(fit[-1][0]) >= 90                      # the seconds decided, and the last line says so
    assert re.search(r"^held-out PSNR: 100% px [\d.]+k/[\d.]+k, \d+ s$", text, re.M)


def test_stats_watch_redirected_writes_a_line_per_interval(tmp_path):
    from buffer import BufferConfig, Coordinator, Writer
    from buffer.check import token_record
    coordinator = Coordinator(BufferConfig(url=str(tmp_path / "buf"), capacity=8, height=16, width=24, min_fill=1))
    writer = Writer(coordinator.store, coordinator)
    for i in range(5):
        writer.write(token_record(i + 1, "near" if i % 2 else "far", 16, 24))
    coordinator.close()
    log = tmp_path / "watch.log"
    with log.open("w") as out:
        proc = subprocess.Popen(_nsf("stats", str(tmp_path / "buf"), "--watch", "--interval", "0.2"),
                                stdout=out, stderr=subprocess.PIPE, cwd=ROOT, text=True)
        try:
            deadline = time.monotonic() + 120           # generous: the first line needs the imports
            while len(log.read_text().splitlines()) < 3 and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=60)
    lines = log.read_text().splitlines()
    assert len(lines) >= 3, err
    assert all(re.fullmatch(r"\d\d:\d\d:\d\d buffer 5/8 \[far:60% near:40%\] ins [\d.]+/s spi 0\.00", line)
               for line in lines[:3]), lines
