"""YAML config files and presets -> typed dataclasses, through common.config (the one
dict <-> dataclass path, whose errors name the key and the file or the ``--set`` that gave the
value). `load(cls, path, overrides)` reads a file (or the defaults), applies ``--set
section.key=value`` overrides and builds `cls`; `resolve_preset` finds a preset among the
shipped ones, the package data of the data-only package `configs` (read through
``importlib.resources``, so an installed wheel finds them as the source tree does).
`ConfigError`, `from_dict`, `to_dict` and `apply_overrides` are common.config's, re-exported here.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TypeVar

import yaml

from common.config import ConfigError, Override, apply_overrides, did_you_mean, from_dict, load_yaml, to_dict

__all__ = ["CONFIG_DIR", "ConfigError", "Override", "apply_overrides", "from_dict", "load", "read_yaml",
           "resolve_preset", "to_dict"]

T = TypeVar("T")

CONFIG_DIR = Path(resources.files("configs"))
"""The folder of the shipped presets: ``configs/`` of the repository (an editable install) or of
site-packages (a wheel); read as files, so the package is installed unzipped, as pip does."""


def resolve_preset(name_or_path: str | Path, kind: str | None = None, given: str | None = None) -> Path:
    """A preset name (`tiny`, or `nerf-tiny`) or a path -> an existing YAML file. given: where
    the name came from (an option such as "--preset", a config key), named first in the error."""
    p = Path(name_or_path)
    candidates = [p]
    if kind:
        candidates.append(CONFIG_DIR / f"{kind}-{name_or_path}.yaml")
    candidates += [CONFIG_DIR / f"{name_or_path}.yaml", CONFIG_DIR / str(name_or_path)]
    for c in candidates:
        if c.is_file():
            return c
    avail = sorted(q.stem.removeprefix(f"{kind}-") for q in CONFIG_DIR.glob(f"{kind or '*'}-*.yaml")) if kind else []
    hint = f" ({kind} presets: {', '.join(avail)}){did_you_mean(name_or_path, avail)}" if avail else ""
    named = f"{given} {name_or_path}" if given else str(name_or_path)
    raise ConfigError(f"{named}: no such config file or {kind + ' ' if kind else ''}preset{hint}")


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{at}: {getattr(e, 'problem', e)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def load(cls: type[T], path: str | Path | None = None, overrides: list[Override] | None = None,
         data: dict | None = None) -> T:
    """Load `cls` from a YAML file (or `data`), then apply ``--set`` overrides."""
    source = str(path) if path is not None else "<defaults>"
    raw = read_yaml(path) if path is not None else dict(data or {})
    raw = apply_overrides(raw, overrides)
    return from_dict(cls, raw, source=source, overrides=overrides)
