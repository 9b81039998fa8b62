"""Small things of the command line (issue 36, item 14): --version, `nsf --help` without torch,
a buffer by name for `nsf stats`, WIDTHxHEIGHT size metavars, typos answered with the nearest
name, non-finite numbers refused, runs named by their run name, files written with the umask."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from conftest import shifted_pair
from nsf.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _refused(argv: list[str], capsys) -> str:
    """Run the CLI in this process; it must exit 2 with one `nsf: error:` line -> the message."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nsf: error: "), lines
    return lines[0].removeprefix("nsf: error: ")


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"nsf {metadata.version('ns-factory')}"


def test_help_imports_neither_torch_nor_a_verbs_options():
    """`nsf --help` and a light verb's --help answer without torch: a fresh interpreter (this one
    has torch already) in the repository root, so that the code of this checkout is the one run."""
    probe = ("import sys\nfrom nsf.cli import main\n"
             "for argv in (['--help'], ['scene', 'list', '--help']):\n"
             "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
             "print('TORCH', 'torch' in sys.modules, 'ray' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "usage: nsf" in done.stdout and "VERB" in done.stdout
    assert done.stdout.strip().splitlines()[-1] == "TORCH False False"


def test_stats_takes_a_buffer_name_as_train_does(tmp_path, capsys):
    from buffer import Store
    ws = tmp_path / "ws"
    Store.create(str(ws / "buffers" / "mine"), capacity=4, height=8, width=12)
    assert main(["stats", "mine", "--json", "--workspace", str(ws)]) == 0
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert stats["capacity"] == 4
    msg = _refused(["stats", "nosuch", "--workspace", str(ws)], capsys)
    assert msg.startswith("buffer 'nosuch' not found (neither a path nor ") and str(ws / "buffers" / "nosuch") in msg


@pytest.mark.parametrize("words", [["export"], ["synth"]])
def test_size_options_show_width_x_height(words, capsys):
    with pytest.raises(SystemExit):
        main([*words, "--help"])
    out = capsys.readouterr().out
    assert "--size WIDTHxHEIGHT" in out and "SIZE_HW" not in out


def test_typos_name_the_nearest_preset_and_key(tmp_path, capsys):
    msg = _refused(["scene", "fit", "room", "--preset", "cpuu", "--workspace", str(tmp_path)], capsys)
    assert msg.startswith("--preset cpuu: no such config file or nerf preset") and msg.endswith("did you mean 'cpu'?"), msg
    config = tmp_path / "mine.yaml"
    config.write_text("model: tiny\nbatch_sise: 2\n")
    msg = _refused(["train", str(config), "--buffer", "none"], capsys)
    assert msg.startswith(f"{config}: batch_sise: unknown key (known: ") and msg.endswith("did you mean 'batch_size'?")
    msg = _refused(["train", "tiny", "--buffer", "none", "--set", "xyz=1"], capsys)
    assert "did you mean" not in msg                                   # nothing close: no guess


@pytest.mark.parametrize("value", ["1e400", "-1e400", ".nan"])
def test_a_number_too_large_to_represent_is_not_finite(value, capsys):
    msg = _refused(["train", "tiny", "--buffer", "none", "--set", f"lr={value}"], capsys)
    assert msg.startswith(f"--set lr={value}: not finite"), msg
    msg = _refused(["train", "tiny", "--buffer", "none", "--set", f"augment.hflip_prob={value}"], capsys)
    assert msg.startswith(f"--set augment.hflip_prob={value}: not finite"), msg


def test_tables_name_a_run_by_its_run_name(tmp_path, capsys):
    from learner.models import save_untrained
    ws = tmp_path / "ws"
    save_untrained(ws / "runs" / "my-run" / "checkpoints" / "step_0000007.pt", "tiny", seed=0)
    data = shifted_pair(tmp_path / "data")
    assert main(["eval", "--model", "my-run", "--dataset", f"folder:{data}", "--iters", "1", "--device", "cpu",
                 "--json", str(tmp_path / "r.json"), "--workspace", str(ws)]) == 0
    assert "my-run step 7 (tiny, 1 iters)" in capsys.readouterr().out.replace("\n", " ")
    assert json.loads((tmp_path / "r.json").read_text())["method"] == "my-run step 7 (tiny, 1 iters)"


def test_checkpoints_and_exports_get_the_users_umask(tmp_path):
    from learner.models import save_untrained
    old = os.umask(0o022)
    try:
        checkpoint = save_untrained(tmp_path / "runs" / "r" / "checkpoints" / "step_0000001.pt", "tiny", seed=0)
        assert main(["export", "--model", str(checkpoint), "--format", "weights", "--out",
                     str(tmp_path / "w.pt"), "--workspace", str(tmp_path)]) == 0
        os.umask(0o027)
        tighter = save_untrained(tmp_path / "t.pt", "tiny", seed=0)
    finally:
        os.umask(old)
    assert (checkpoint.stat().st_mode & 0o777) == 0o644
    assert ((tmp_path / "w.pt").stat().st_mode & 0o777) == 0o644
    assert (tighter.stat().st_mode & 0o777) == 0o640
    assert not list(tmp_path.rglob("*.tmp"))                          # no temporary file left beside them
