"""What a user sees when the command line refuses input: one line, in the user's words (the
option or file that gave the bad value, the allowed range), no internals, exit status 2."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from nsf.cli import main

# Words of the code a user should never have to read in a message.
INTERNALS = re.compile(r"Error\b|Store\.|=True|=False|\(\)|Traceback|Config\b|__")


def _refused(argv: list[str], capsys) -> str:
    """Run the CLI; it must exit 2 with exactly one stderr line and nothing internal in it."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("nsf: error: "), lines[0]
    assert not INTERNALS.search(lines[0]), lines[0]
    return lines[0].removeprefix("nsf: error: ")


@pytest.mark.parametrize("argv,message", [
    (["train", "tiny", "--buffer", "none", "--set", "augment.hflip_prob=2"],
     "--set augment.hflip_prob=2: must be in [0, 1], got 2.0"),
    (["train", "tiny", "--buffer", "none", "--set", "lr=0"], "--set lr=0: must be > 0, got 0.0"),
    (["train", "tiny", "--buffer", "none", "--set", "crop=[8,64]"], "--set crop=[8,64]: must be >= 16, got [8, 64]"),
    (["train", "tiny", "--buffer", "none", "--steps", "0"], "--steps 0: must be >= 1, got 0"),
    (["run", "tiny", "--local", "--set", "workers.per_scene=0"], "--set workers.per_scene=0: must be >= 1, got 0"),
    (["run", "tiny", "--local", "--set", "workers.triplets.ao_threshold=1.5"],
     "--set workers.triplets.ao_threshold=1.5: must be in [0, 1], got 1.5"),
    (["run", "tiny", "--local", "--set", "runtime.max_seconds=-1"], "--set runtime.max_seconds=-1: must be > 0, got -1.0"),
    (["run", "tiny", "--local", "--set", "learner.crop=abc"], "--set learner.crop=abc: expected a list, got 'abc'"),
    (["run", "tiny", "--local", "--set", "runtime.max_seconds=soon"],
     "--set runtime.max_seconds=soon: expected a number or null, got 'soon'"),
    (["scene", "fit", "room", "--seconds", "-2"], "--seconds -2: must be >= 0, got -2.0"),
])
def test_bad_values_name_the_option_and_the_range(argv, message, tmp_path, capsys):
    assert _refused([*argv, "--workspace", str(tmp_path)], capsys) == message


def test_unknown_keys_name_the_set_not_the_file(tmp_path, capsys):
    msg = _refused(["scene", "fit", "room", "--set", "fit.stpes=3", "--workspace", str(tmp_path)], capsys)
    assert msg.startswith("--set fit.stpes=3: unknown key (known: ") and "steps" in msg and "yaml" not in msg
    msg = _refused(["run", "tiny", "--local", "--set", "learner.stpes=3", "--workspace", str(tmp_path)], capsys)
    assert msg.startswith("--set learner.stpes=3: unknown key (known: ")
    msg = _refused(["train", "tiny", "--buffer", "none", "--set", "fit.stpes=3"], capsys)
    assert msg.startswith("--set fit.stpes=3: fit: unknown key (known: ")    # no section fit in a train config


def test_a_check_across_keys_names_the_file_and_the_set(tmp_path, capsys):
    msg = _refused(["train", "tiny", "--buffer", "none", "--set", "augment.eraser_size=[100,50]"], capsys)
    assert re.fullmatch(r".*configs/train-tiny\.yaml with --set augment\.eraser_size=\[100,50\]: augment: "
                        r"eraser_size must be \(min, max\) with min <= max, got \[100, 50\]", msg), msg


def test_values_from_a_file_name_the_file_and_the_key(tmp_path, capsys):
    config = tmp_path / "mine.yaml"
    config.write_text("model: tiny\ncrop: [64, 96]\naugment:\n  hflip_prob: 2\n")
    msg = _refused(["train", str(config), "--buffer", "none"], capsys)
    assert msg == f"{config}: augment.hflip_prob: must be in [0, 1], got 2.0"
    config.write_text("model: tiny\nstpes: 3\n")
    assert _refused(["train", str(config), "--buffer", "none", "--set", "lr=1e-3"],
                    capsys).startswith(f"{config}: stpes: unknown key (known: ")


def test_not_a_buffer_and_bad_files_speak_plainly(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    msg = _refused(["stats", str(empty)], capsys)
    assert msg.startswith(f"{empty}: not a replay buffer (nothing there); pass a buffer folder written by `nsf run`")
    bad_json = tmp_path / "a.json"
    bad_json.write_text('{"method": ')
    assert _refused(["eval", "--compare", str(bad_json), str(bad_json)], capsys) == (
        f"{bad_json}: not JSON (line 1: Expecting value); pass files written by nsf eval --json")
    bad_ckpt = tmp_path / "model.pt"
    bad_ckpt.write_bytes(b"not a checkpoint")
    assert _refused(["predict", "--model", str(bad_ckpt), str(bad_json), str(bad_json), "--out",
                     str(tmp_path / "d.pfm")], capsys).startswith(f"checkpoint {bad_ckpt} is damaged or not")


def test_existing_scene_names_the_flag(tmp_path, capsys):
    argv = ["synth", "room", "--views", "3", "--size", "16x12", "--supersample", "1", "--texture-size", "8",
            "--workspace", str(tmp_path)]
    assert main(argv) == 0
    capsys.readouterr()
    assert _refused(argv, capsys) == (f"{tmp_path / 'scenes' / 'room'}: scene 'room' exists; pass --force to "
                                      f"replace it")


def test_set_error_in_a_fresh_process_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "nsf", "train", "tiny", "--buffer", "none",
                           "--set", "augment.hflip_prob=2"], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == "nsf: error: --set augment.hflip_prob=2: must be in [0, 1], got 2.0\n"
