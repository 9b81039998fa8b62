"""The YAML -> dataclass loader: unknown keys and wrong types are one-line errors naming key and file."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from nsf.config import ConfigError, apply_overrides, from_dict, load, to_dict


@dataclass
class Inner:
    steps: int = 10
    lr: float = 1e-3
    mode: Literal["a", "b"] = "a"


@dataclass
class Outer:
    name: str = "x"
    sizes: list[int] = field(default_factory=lambda: [1, 2])
    inner: Inner = field(default_factory=Inner)
    extra: float | None = None


def test_nested_load_and_types(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("name: y\nsizes: [3, 4]\ninner:\n  steps: 5\n  lr: 1\n")
    out = load(Outer, cfg)
    assert out == Outer(name="y", sizes=[3, 4], inner=Inner(steps=5, lr=1.0))
    assert isinstance(out.inner.lr, float)
    assert to_dict(out)["inner"] == {"steps": 5, "lr": 1.0, "mode": "a"}


def test_unknown_key_names_key_and_file(tmp_path):
    cfg = tmp_path / "job.yaml"
    cfg.write_text("inner:\n  stpes: 5\n")
    with pytest.raises(ConfigError) as e:
        load(Outer, cfg)
    msg = str(e.value)
    assert "job.yaml" in msg and "inner.stpes" in msg and "unknown key" in msg and "\n" not in msg


@pytest.mark.parametrize("text,key", [("inner:\n  steps: ten\n", "inner.steps"),
                                      ("inner:\n  steps: 1.5\n", "inner.steps"),
                                      ("sizes: 3\n", "sizes"),
                                      ("inner:\n  mode: c\n", "inner.mode"),
                                      ("inner: 4\n", "inner")])
def test_wrong_type_names_key(tmp_path, text, key):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    with pytest.raises(ConfigError) as e:
        load(Outer, cfg)
    assert key in str(e.value) and "bad.yaml" in str(e.value)


def test_overrides_parse_yaml_values():
    data = apply_overrides({"inner": {"steps": 1}}, ["inner.steps=7", "sizes=[5,6]", "extra=null", "name=z"])
    out = from_dict(Outer, data)
    assert out.inner.steps == 7 and out.sizes == [5, 6] and out.extra is None and out.name == "z"
    with pytest.raises(ConfigError):
        apply_overrides({}, ["novalue"])
    with pytest.raises(ConfigError) as e:
        from_dict(Outer, apply_overrides({}, ["inner.nope=1"]), source="--set")
    assert "inner.nope" in str(e.value)


def test_invalid_yaml_and_missing_file(tmp_path):
    cfg = tmp_path / "broken.yaml"
    cfg.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="broken.yaml"):
        load(Outer, cfg)
    with pytest.raises(ConfigError, match="not found"):
        load(Outer, tmp_path / "missing.yaml")
