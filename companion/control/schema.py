"""Typed, validated parameter sets.

Every configuration in the project (experiment files, vehicle files, mission
files, controller parameter files) is YAML that is loaded into frozen
dataclasses by :func:`build`.  Validation happens once, at load, and every
error names the place (file and key path), the offending value and what is
allowed, in one line.

Range limits are declared next to the field with :func:`field`::

    @dataclass(frozen=True)
    class GPCParams:
        N: int = field(200, ge=1, doc="prediction horizon")

This module is pure: :func:`build` works on mappings; :func:`load_yaml` is the
one place that reads a YAML file and turns parse errors into
:class:`ConfigError`.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import types
import typing
from typing import Any, Mapping

import yaml

__all__ = ["ConfigError", "field", "build", "load_yaml", "load_file", "to_mapping", "check", "shipped_file"]


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    ``str(err)`` is one line: ``<where>: <key>: <problem>``.
    """

    def __init__(self, where: str, key: str, problem: str):
        self.where = where
        self.key = key
        self.problem = problem
        prefix = f"{where}: " if where else ""
        keypart = f"{key}: " if key else ""
        super().__init__(f"{prefix}{keypart}{problem}")


_MISSING = dataclasses.MISSING


def field(default: Any = _MISSING, *, ge=None, gt=None, le=None, lt=None,
          choices=None, doc: str = "", default_factory: Any = _MISSING):
    """A dataclass field with validation metadata (inclusive/exclusive bounds, choices)."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "doc": doc}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    lo = ("[", meta["ge"]) if meta.get("ge") is not None else ("(", meta["gt"]) if meta.get("gt") is not None else None
    hi = ("]", meta["le"]) if meta.get("le") is not None else (")", meta["lt"]) if meta.get("lt") is not None else None
    if lo or hi:
        lo_b, lo_v = lo if lo else ("(", "-inf")
        hi_b, hi_v = hi if hi else (")", "inf")
        parts.append(f"allowed {lo_b}{lo_v}, {hi_v}{hi_b}")
    if meta.get("choices") is not None:
        parts.append("allowed one of " + ", ".join(map(str, meta["choices"])))
    return "; ".join(parts)


def check(value: Any, meta: Mapping[str, Any], where: str, key: str) -> None:
    """Check one scalar against the bounds and choices in ``meta``."""
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise ConfigError(where, key, f"value {value!r} not allowed; {_range_text(meta)}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(where, key, f"value {value!r} is not finite")
        bad = ((meta.get("ge") is not None and value < meta["ge"])
               or (meta.get("gt") is not None and value <= meta["gt"])
               or (meta.get("le") is not None and value > meta["le"])
               or (meta.get("lt") is not None and value >= meta["lt"]))
        if bad:
            raise ConfigError(where, key, f"value {value!r} out of range; {_range_text(meta)}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin is typing.Union or (hasattr(types, "UnionType") and isinstance(tp, types.UnionType)):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, key)
            except ConfigError:
                continue
        raise ConfigError(where, key, f"value {value!r} does not fit {_type_name(tp)}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(where, key, f"value {value!r} not allowed; allowed one of {', '.join(map(str, args))}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(where, key, f"expected a mapping for {_type_name(tp)}, got {value!r}")
        return build(tp, value, where, prefix=key)
    if origin in (tuple,):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(where, key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], where, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(where, key, f"expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, where, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (list,):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(where, key, f"expected a list, got {value!r}")
        return [_convert(v, args[0] if args else Any, where, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(where, key, f"expected a mapping, got {value!r}")
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _convert(v, vt, where, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(where, key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(where, key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(where, key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(where, key, f"value {value!r} is not finite")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(where, key, f"expected a string, got {value!r}")
        return value
    return value


def build(cls: type, data: Mapping[str, Any] | None, where: str = "", prefix: str = ""):
    """Build dataclass ``cls`` from ``data``; unknown keys, wrong types and out-of-range values raise."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(where, prefix, f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(where, f"{prefix}.{k}" if prefix else str(k), f"unknown key; allowed keys: {allowed}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            value = _convert(data[name], hints[name], where, key)
            check(value, f.metadata, where, key)
            kwargs[name] = value
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(where, key, "required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        if exc.where:
            raise
        raise ConfigError(where, f"{prefix}.{exc.key}" if prefix and exc.key else (exc.key or prefix), exc.problem) from None
    return obj


def load_yaml(path: str | pathlib.Path) -> Any:
    """Read a YAML file; a missing file or a parse error becomes one-line :class:`ConfigError`."""
    p = pathlib.Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(str(p), "", "file not found") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        loc = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(str(p), "", f"invalid YAML: {loc}{problem}") from None


def shipped_file(name_or_path: str, folder: pathlib.Path, what: str) -> pathlib.Path:
    """A YAML file shipped in ``folder`` by name (its stem), or a path to one."""
    p = pathlib.Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    cand = pathlib.Path(folder) / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    names = ", ".join(sorted(q.stem for q in pathlib.Path(folder).glob("*.yaml")))
    raise ConfigError(str(name_or_path), "", f"no such {what}; shipped: {names}, or give a .yaml path")


def load_file(cls: type, path: str | pathlib.Path):
    """Load and validate a YAML file into dataclass ``cls``."""
    return build(cls, load_yaml(path), str(path))


def to_mapping(obj: Any) -> Any:
    """Plain data (dicts, lists, scalars) from a dataclass tree, suitable for YAML/JSON."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj
