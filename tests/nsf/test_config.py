"""The YAML -> dataclass loader: unknown keys and wrong types are one-line errors naming key and file."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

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


def test_exponent_floats_without_a_dot_are_numbers_in_files_and_overrides(tmp_path):
    # YAML 1.1 (PyYAML's default) reads 1e-3 as a string, which the float fields would refuse
    cfg = tmp_path / "c.yaml"
    cfg.write_text("inner: {lr: 2e-3}\nextra: -1E+2\nname: 1e3x\n")
    out = load(Outer, cfg)
    assert (out.inner.lr, out.extra, out.name) == (0.002, -100.0, "1e3x")
    out = from_dict(Outer, apply_overrides({}, ["inner.lr=1e-3", "extra=5e0"]))
    assert (out.inner.lr, out.extra) == (0.001, 5.0)


def test_invalid_yaml_and_missing_file(tmp_path):
    cfg = tmp_path / "broken.yaml"
    cfg.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="broken.yaml"):
        load(Outer, cfg)
    with pytest.raises(ConfigError, match="not found"):
        load(Outer, tmp_path / "missing.yaml")


@dataclass
class Ranged:
    prob: float = field(default=0.5, metadata={"range": "[0, 1]"})
    rate: float = field(default=1.0, metadata={"range": "(0, inf)"})
    share: float = field(default=0.1, metadata={"range": "[0, 1)"})
    sizes: tuple[int, int] = field(default=(16, 32), metadata={"range": "[16, inf)"})
    limit: float | None = field(default=None, metadata={"range": "(0, inf)"})


@pytest.mark.parametrize("data,message", [
    ({"prob": 1.5}, "prob: must be in [0, 1], got 1.5"), ({"prob": -0.1}, "prob: must be in [0, 1], got -0.1"),
    ({"rate": 0}, "rate: must be > 0, got 0.0"), ({"share": 1}, "share: must be in [0, 1), got 1.0"),
    ({"sizes": [16, 8]}, "sizes: must be >= 16, got [16, 8]"), ({"limit": 0}, "limit: must be > 0, got 0.0")])
def test_range_metadata_refuses_values_outside(data, message):
    with pytest.raises(ConfigError) as e:
        from_dict(Ranged, data, source="r.yaml")
    assert str(e.value) == f"r.yaml: {message}"


def test_range_metadata_accepts_its_bounds():
    out = from_dict(Ranged, {"prob": 1, "share": 0, "sizes": [16, 16], "limit": None, "rate": 1e-9})
    assert (out.prob, out.share, out.sizes, out.limit) == (1.0, 0.0, (16, 16), None)


def test_errors_name_the_override_that_gave_the_value(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("inner:\n  steps: 5\n")
    with pytest.raises(ConfigError) as e:
        load(Outer, cfg, ["inner.steps=ten"])
    assert str(e.value) == "--set inner.steps=ten: expected an integer, got 'ten'"
    with pytest.raises(ConfigError) as e:                       # a whole section set by one override
        load(Outer, cfg, ["inner={steps: 1, mode: c}"])
    assert str(e.value) == "--set inner={steps: 1, mode: c}: inner.mode: expected one of ['a', 'b'], got 'c'"
    with pytest.raises(ConfigError) as e:                       # a flag's own words
        load(Outer, cfg, [("--steps 1.5", "inner.steps=1.5")])
    assert str(e.value) == "--steps 1.5: expected an integer, got 1.5"
    with pytest.raises(ConfigError) as e:                       # the file's value, an unrelated override
        cfg.write_text("inner:\n  steps: ten\n")
        load(Outer, cfg, ["name=z"])
    assert str(e.value) == f"{cfg}: inner.steps: expected an integer, got 'ten'"


def _config_classes():
    """Every dataclass reachable from the top-level configs loaded from YAML."""
    import dataclasses
    import typing

    from factory.nerf.config import NerfConfig
    from learner.config import TrainConfig
    from nsf.jobconfig import JobConfig
    seen, todo = [], [JobConfig, NerfConfig, TrainConfig]
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        todo += [tp for tp in typing.get_type_hints(cls).values() if dataclasses.is_dataclass(tp)]
    return seen


@dataclass
class Renamed:
    inner: Inner = field(default_factory=Inner)
    RENAMED: ClassVar[dict[str, str]] = {"old": "inner"}


def test_a_renamed_key_is_refused_in_a_config_and_read_in_stored_data():
    with pytest.raises(ConfigError, match=r"^c\.yaml: old: renamed to inner: use that name$"):
        from_dict(Renamed, {"old": {"steps": 3}}, source="c.yaml")
    assert from_dict(Renamed, {"old": {"steps": 3}}, stored=True) == Renamed(Inner(steps=3))
    assert to_dict(Renamed()) == {"inner": {"steps": 10, "lr": 1e-3, "mode": "a"}}   # no class table


def test_every_declared_range_parses_and_holds_its_default():
    import dataclasses
    ranged = 0
    for cls in _config_classes():
        if cls.__name__ == "JobConfig":      # needs scenes; its sections are checked one by one
            continue
        default = cls()
        assert from_dict(cls, to_dict(default)) == default, cls.__name__   # the loader checks every range
        ranged += sum("range" in f.metadata for f in dataclasses.fields(cls))
    assert ranged > 50


def test_a_job_files_relative_capture_paths_are_read_against_its_folder(tmp_path, monkeypatch):
    """A job file's PATH and NAME=PATH scene entries are read against the file's folder, from
    whatever folder the job is loaded; other entries and absolute paths stay as written, and a
    --set scenes=[...] path stays relative to the current folder."""
    import yaml

    from nsf.config import CONFIG_DIR
    from nsf.job.scenes import check_scene, parse_entry
    from nsf.jobconfig import load_job

    for name in ("desk", "room"):
        (tmp_path / "captures" / name).mkdir(parents=True)
    job = yaml.safe_load((CONFIG_DIR / "job-tiny.yaml").read_text())
    job["scenes"] = ["cap=../captures/desk", "../captures/room", "synth:s:forward", "lab", "abs=/data/x", "h=~/y"]
    path = tmp_path / "jobs" / "job.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(job))
    elsewhere = tmp_path / "elsewhere" / "deeper"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    config = load_job(Path("../../jobs/job.yaml"), tmp_path / "ws")
    assert config.scenes == [f"cap={tmp_path / 'captures' / 'desk'}", str(tmp_path / "captures" / "room"),
                             "synth:s:forward", "lab", "abs=/data/x", "h=~/y"]
    for text in config.scenes[:2]:
        check_scene(parse_entry(text), tmp_path / "ws", config)   # JobError were the capture not found
    assert [parse_entry(t).name for t in config.scenes[:2]] == ["cap", "room"]
    given = load_job(path, tmp_path / "ws", ["scenes=[o=../captures/desk]"])
    assert given.scenes == ["o=../captures/desk"]                # the command line's: the current folder's
