"""Output paths are checked before a command works: a path under a plain file, a folder where a
file goes or a file where a folder goes is one line naming the option, exit 2, and nothing the
command would have done first (loading a dataset, a model, a config) happens before it."""
from __future__ import annotations

import numpy as np
import pytest

from nsf.cli import main


def _refused(argv: list[str], capsys) -> str:
    """Run the CLI in this process; it must exit 2 with one `nsf: error:` line -> the message."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nsf: error: "), lines
    assert "Errno" not in lines[0], lines[0]
    return lines[0].removeprefix("nsf: error: ")


@pytest.fixture
def afile(tmp_path):
    """A plain file, where the outputs below want a folder."""
    path = tmp_path / "afile"
    path.write_text("not a folder\n")
    return path


def test_a_workspace_that_is_a_file_is_refused_by_every_verb(afile, tmp_path, capsys):
    for argv in (["scene", "list"], ["synth", "room", "--views", "4"], ["stats", str(tmp_path / "nothing")]):
        msg = _refused([*argv, "--workspace", str(afile)], capsys)
        assert msg.startswith(f"--workspace {afile}: is a file, not a folder"), msg
    assert afile.read_text() == "not a folder\n"


def test_outputs_under_a_file_are_refused_before_the_work(afile, tmp_path, capsys):
    missing = tmp_path / "missing"          # every input below is missing: the output is what is reported
    ws = ["--workspace", str(tmp_path / "ws")]
    cases = {
        "--json": ["eval", "--method", "sgbm", "--dataset", f"folder:{missing}", "--json", f"{afile}/r.json"],
        "--out": ["predict", "--method", "sgbm", str(missing / "l.png"), str(missing / "r.png"),
                  "--out", f"{afile}/d.pfm"],
        "--vis": ["predict", "--method", "sgbm", str(missing / "l.png"), str(missing / "r.png"),
                  "--out", str(tmp_path / "d.pfm"), "--vis", f"{afile}/sub/d.png"],
        "--plot": ["stats", str(missing), "--plot", f"{afile}/p.png"],
    }
    for option, argv in cases.items():
        msg = _refused([*argv, *ws], capsys)
        path = argv[argv.index(option) + 1]
        assert msg.startswith(f"{option} {path}: {afile} is a file, not a folder"), msg
    msg = _refused(["export", "--model", str(missing / "m.pt"), "--format", "weights", "--out", f"{afile}/m.pt", *ws],
                   capsys)
    assert msg.startswith(f"--out {afile}/m.pt: {afile} is a file"), msg
    msg = _refused(["scene", "render", "nosuchscene", "--out", str(afile), "--count", "1", *ws], capsys)
    assert msg.startswith(f"--out {afile}: is a file, not a folder"), msg
    msg = _refused(["demo", "--out", str(afile), "--config", str(missing / "job.yaml"), *ws], capsys)
    assert msg.startswith(f"--out {afile}: is a file, not a folder"), msg
    msg = _refused(["eval", "--method", "sgbm", "--dataset", f"folder:{missing}", "--json", str(tmp_path), *ws], capsys)
    assert msg.startswith(f"--json {tmp_path}: is a folder; pass a file path"), msg
    assert not (tmp_path / "ws").exists() and not (tmp_path / "d.pfm").exists()


def test_missing_folders_above_an_output_are_created(tmp_path, capsys):
    """The check refuses only what cannot be written: a new nested path is written as before."""
    import cv2
    rng = np.random.default_rng(0)
    left = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    right = np.roll(left, -3, axis=1)         # the right view of a plane at disparity 3
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    out = tmp_path / "new" / "deeper" / "d.pfm"
    assert main(["predict", "--method", "sgbm", str(tmp_path / "l.png"), str(tmp_path / "r.png"),
                 "--out", str(out), "--ndisp", "16", "--workspace", str(tmp_path / "ws")]) == 0
    assert out.is_file() and out.stat().st_size > 48 * 64 * 4
