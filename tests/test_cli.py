"""The command line: every verb has --help; errors are one line and a non-zero exit."""
from __future__ import annotations

import subprocess
import sys

import pytest

from nsf.cli import COMMANDS, main

VERBS = [verb.split() for verb, _ in COMMANDS]


def test_top_level_help_lists_every_verb(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for words in VERBS:
        assert words[0] in out


@pytest.mark.parametrize("words", VERBS, ids=[" ".join(w) for w in VERBS])
def test_each_verb_has_help(words, capsys):
    with pytest.raises(SystemExit) as e:
        main([*words, "--help"])
    assert e.value.code == 0
    assert "usage: nsf " + " ".join(words) in capsys.readouterr().out


def test_error_is_one_line_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "nsf", "--workspace", str(tmp_path), "scene", "fit", "no-such-scene"],
                          capture_output=True, text=True)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nsf: error:"), proc.stderr
    assert "Traceback" not in proc.stderr
