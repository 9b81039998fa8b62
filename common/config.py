"""Typed dataclasses <-> plain dicts (YAML, JSON, msgpack, checkpoints): the one path every
config and every stored config takes, with errors that name the key and where its value came from.

`from_dict(cls, data, source=...)` builds a dataclass (nested dataclass fields take nested
mappings); `to_dict` gives the plain values back. An unknown key, a value of the wrong type or one
out of its field's range is a `ConfigError` whose message is one line naming the key and the file,
or the ``--set`` that gave the value: ``configs/job-tiny.yaml: learner.stpes: unknown key (known:
steps, batch_size, ...)``, ``--set augment.hflip_prob=2: must be in [0, 1], got 2.0``. A key that a
dataclass lists in its ``RENAMED`` class table (old name -> new) is refused naming the new one,
except in data an older version stored (``stored=True``, e.g. a checkpoint's config), where it is
read under its new name. ``--set section.key=value`` overrides (`apply_overrides`) are parsed with
YAML rules (``3`` is an int, ``[1,2]`` a list).

Ranges: a dataclass field declares its allowed values as an interval in its metadata,
``field(default=0.5, metadata={"range": "[0, 1]"})`` (``[``/``]`` closed, ``(``/``)`` open,
``inf`` for no bound); the loader checks it (for a list or tuple: every item), so the packages
need no checks of their own for single values. Checks across fields stay in ``__post_init__``.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from typing import Any, TypeVar

import yaml

from common.errors import UserError

T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A bad configuration value or key; the message names the key and the file or the option
    (``--set``, a flag) that gave the value."""


Override = typing.Union[str, tuple[str, str]]
"""One override: ``"section.key=value"`` (shown as ``--set section.key=value`` in errors), or
``(shown, "section.key=value")`` for a value a command flag gave (``("--steps 0", "steps=0")``)."""


def _split_override(item: Override, source: str = "--set") -> tuple[str, list[str], str]:
    """An override -> (the text shown in errors, its key path, its raw YAML value)."""
    shown, text = item if isinstance(item, tuple) else (f"{source} {item}", item)
    if "=" not in text:
        raise ConfigError(f"{shown}: expected section.key=value")
    path, raw = text.split("=", 1)
    keys = [k for k in path.strip().split(".") if k]
    if not keys:
        raise ConfigError(f"{shown}: empty key")
    return shown, keys, raw


def _key_path(where: str) -> list[str]:
    """``learner.crop[0]`` -> ``["learner", "crop"]``: the keys an override could name."""
    return [re.sub(r"(\[\d+\])+$", "", k) for k in where.split(".") if k]


@dataclasses.dataclass(frozen=True)
class _Origin:
    """Where the values being loaded came from: a config file and the overrides applied over it."""
    source: str
    overrides: tuple[tuple[str, tuple[str, ...]], ...] = ()   # (shown, key path), in order
    stored: bool = False          # data an older version wrote: renamed keys read under their new names

    def error(self, where: str, text: str, across_fields: bool = False) -> ConfigError:
        """A one-line error about the value at `where` (dotted key path). It names the last
        override that set that key, a section above it or a key below it; otherwise the file.
        `across_fields`: a check over a section's keys, which the file and every override in the
        section made together."""
        path = tuple(_key_path(where))
        touching = [(shown, keys) for shown, keys in self.overrides
                    if keys[:len(path)] == path or path[:len(keys)] == keys]
        at = f"{where}: " if where else ""
        if touching and not across_fields:
            shown, keys = touching[-1]
            return ConfigError(f"{shown}: {'' if keys == path else at}{text}")
        if touching:
            return ConfigError(f"{self.source} with {' '.join(s for s, _ in touching)}: {at}{text}")
        return ConfigError(f"{self.source}: {at}{text}")


def _describe(tp: Any) -> str:
    """A type as the user reads it: ``an integer``, ``a number or null``, ``one of ['a', 'b']``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin is typing.Literal:
        return f"one of {list(args)}"
    if dataclasses.is_dataclass(tp) or origin is dict or tp is dict:
        return "a mapping"
    if origin in (list, tuple) or tp in (list, tuple):
        return "a list"
    names = {bool: "true/false", int: "an integer", float: "a number", str: "a string", type(None): "null"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _interval(text: str) -> tuple[float, float, bool, bool]:
    """``"[0, 1)"`` -> (low, high, low included, high included)."""
    m = re.fullmatch(r"\s*([\[(])\s*([^,\s]+)\s*,\s*([^,\s]+)\s*([\])])\s*", text)
    if not m:
        raise ValueError(f"range metadata {text!r}: write an interval such as '[0, 1]' or '(0, inf)'")
    return float(m[2]), float(m[3]), m[1] == "[", m[4] == "]"


def _range_text(text: str) -> str:
    """An interval as a requirement: ``[1, inf)`` -> ``>= 1``, ``(0, 1]`` -> ``in (0, 1]``."""
    low, high, low_in, high_in = _interval(text)
    if high == float("inf"):
        return f"{'>=' if low_in else '>'} {low:g}"
    if low == float("-inf"):
        return f"{'<=' if high_in else '<'} {high:g}"
    return f"in {'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"


def _check_range(value: Any, interval: str, where: str, origin: _Origin) -> None:
    low, high, low_in, high_in = _interval(interval)
    items = value if isinstance(value, (list, tuple)) else [value]
    for v in items:
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if not ((low <= v if low_in else low < v) and (v <= high if high_in else v < high)):
            raise origin.error(where, f"must be {_range_text(interval)}, got {_show(value)}")


def _show(value: Any) -> str:
    return str(list(value)) if isinstance(value, tuple) else repr(value)


def _convert(tp: Any, value: Any, where: str, origin: _Origin) -> Any:
    kind, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if isinstance(value, float) and not math.isfinite(value):   # 1e400 reads as inf; no key takes inf or nan
        raise origin.error(where, f"not finite (read as {value!r}); give a finite number")
    if kind in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where, origin)
            except ConfigError:
                pass
        raise origin.error(where, f"expected {_describe(tp)}, got {value!r}")
    if kind is typing.Literal:
        if value not in args:
            raise origin.error(where, f"expected one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise origin.error(where, f"expected a mapping of its keys, got {value!r}")
        return _from_dict(tp, value, origin, prefix=f"{where}.")
    if kind in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise origin.error(where, f"expected a list, got {value!r}")
        if kind is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise origin.error(where, f"expected {len(args)} items, got {len(value)}")
            return tuple(_convert(a, v, f"{where}[{i}]", origin) for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        out = [_convert(item, v, f"{where}[{i}]", origin) for i, v in enumerate(value)]
        return tuple(out) if (kind is tuple or tp is tuple) else out
    if kind is dict or tp is dict:
        if not isinstance(value, dict):
            raise origin.error(where, f"expected a mapping, got {value!r}")
        vt = args[1] if len(args) == 2 else Any
        return {k: _convert(vt, v, f"{where}.{k}", origin) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise origin.error(where, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise origin.error(where, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise origin.error(where, f"expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise origin.error(where, f"expected a string, got {value!r}")
        return value
    return value


def did_you_mean(name: str, known) -> str:
    """``"; did you mean 'steps'?"`` naming the known name closest to a mistyped one (difflib's
    ratio >= 0.6), else ''; the end of an error message."""
    close = difflib.get_close_matches(str(name), sorted(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def from_dict(cls: type[T], data: dict, *, source: str = "<config>", prefix: str = "",
              overrides: list[Override] | None = None, stored: bool = False) -> T:
    """Build dataclass `cls` from `data`; nested dataclass fields take nested mappings.

    `source` names the file the data came from and `overrides` the ``--set`` items already
    applied to it (`apply_overrides`), so that an error names whichever gave the bad value.
    `stored`: the data is a config an earlier run wrote (a checkpoint's), which may hold a key
    under the name a ``RENAMED`` table gives as old: it is read under its new name."""
    parsed = tuple((shown, tuple(keys)) for shown, keys, _ in map(_split_override, overrides or []))
    return _from_dict(cls, data, _Origin(source, parsed, stored), prefix)


def _from_dict(cls: type[T], data: dict, origin: _Origin, prefix: str = "") -> T:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise origin.error(prefix.rstrip("."), f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in data.items():
        if origin.stored and key not in fields and key in getattr(cls, "RENAMED", {}):
            key = cls.RENAMED[key]                  # an earlier version's name, read as the new one
        where = f"{prefix}{key}"
        if key not in fields:
            if key in getattr(cls, "RENAMED", {}):  # a class's old key -> its new name
                raise origin.error(where, f"renamed to {prefix}{cls.RENAMED[key]}: use that name")
            raise origin.error(where, f"unknown key (known: {', '.join(sorted(fields))}){did_you_mean(key, fields)}")
        kwargs[key] = _convert(hints[key], value, where, origin)
        if "range" in fields[key].metadata:
            _check_range(kwargs[key], fields[key].metadata["range"], where, origin)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise origin.error(prefix.rstrip("."), str(e), across_fields=True) from None


def to_dict(obj: Any) -> Any:
    """A dataclass (or nested structure of them) as plain YAML/JSON/msgpack-able values."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


class _Loader(yaml.SafeLoader):
    """SafeLoader reading floats as YAML 1.2 does: ``1e-3`` is a number (YAML 1.1, PyYAML's
    default, needs a dot: ``1.0e-3``, and reads ``1e-3`` as a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?|[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)"
               r"|\.[0-9_]+(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))


def load_yaml(text: str):
    """YAML text -> plain values (safe: no objects), floats as YAML 1.2 reads them."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


def apply_overrides(data: dict, overrides: list[Override] | None, source: str = "--set") -> dict:
    """Apply ``section.key=value`` overrides to a nested dict (values parsed as YAML)."""
    data = dict(data or {})
    for item in overrides or []:
        shown, keys, raw = _split_override(item, source)
        node = data
        for k in keys[:-1]:
            child = node.get(k)
            child = dict(child) if isinstance(child, dict) else {}
            node[k] = child
            node = child
        try:
            node[keys[-1]] = load_yaml(raw)
        except yaml.YAMLError as e:
            raise ConfigError(f"{shown}: the value is not valid YAML ({getattr(e, 'problem', e)})") from None
    return data
