"""The command line: every verb has --help; errors are one line and a non-zero exit."""
from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from buffer.errors import BufferError
from common.errors import UserError
from factory.errors import FactoryError
from learner.errors import LearnerError
from nsf.cli import COMMANDS, main
from nsf.config import ConfigError
from nsf.errors import JobError

ROOT = Path(__file__).resolve().parents[2]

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


def _exception_classes() -> list[type]:
    """Every exception class the packages define (read from the source, then imported)."""
    found = []
    for folder in ("common", "factory", "buffer", "learner", "nsf"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text())
            names = [node.name for node in tree.body if isinstance(node, ast.ClassDef)
                     and any(isinstance(b, ast.Name) and b.id.endswith(("Error", "Exception")) for b in node.bases)]
            if names:
                module = importlib.import_module(".".join(path.relative_to(ROOT).with_suffix("").parts))
                found += [getattr(module, name) for name in names]
    return found


def test_every_error_class_of_the_packages_is_a_user_error():
    classes = _exception_classes()
    assert {BufferError, FactoryError, LearnerError, ConfigError, JobError} <= set(classes)
    assert [c for c in classes if not issubclass(c, UserError)] == []


@pytest.mark.parametrize("argv,error", [
    (["run", "tiny", "--local", "--set", "scenes=[nope]"], JobError),      # nsf/job/scenes.py
    (["scene", "fit", "nope"], FactoryError),                               # factory.scene
    (["stats", "{tmp}"], BufferError),                                      # buffer.store
    (["predict", "--model", "{tmp}/model.pt", "l.png", "r.png", "--out", "d.pfm"], LearnerError),
    (["train", "tiny", "--buffer", "none", "--set", "lr=0"], ConfigError),  # the config loader
], ids=["job", "factory", "buffer", "learner", "config"])
def test_a_user_error_raised_deep_in_a_command_is_one_line_exit_2(argv, error, tmp_path, capsys):
    (tmp_path / "model.pt").write_bytes(b"not a checkpoint")
    argv = [a.format(tmp=tmp_path) for a in argv] + ["--workspace", str(tmp_path / "ws")]
    with pytest.raises(error) as raised:                   # --debug: the error itself propagates
        main([*argv, "--debug"])
    capsys.readouterr()
    assert main(argv) == 2
    assert capsys.readouterr().err == f"nsf: error: {str(raised.value).splitlines()[0]}\n"
