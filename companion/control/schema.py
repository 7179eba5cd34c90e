"""Typed, validated parameter sets (pure: no files; reading YAML is :mod:`companion.config`'s job).

Every configuration in the project (experiment files, vehicle files, mission
files, controller parameter files) is YAML that is loaded into frozen
dataclasses by :func:`build`.  Validation happens once, at load, and every
error names the place (file and key path), the offending value and what is
allowed, in one line.

Range limits are declared next to the field with :func:`field`::

    @dataclass(frozen=True)
    class GPCParams:
        N: int = field(200, ge=1, doc="prediction horizon")

Partial overrides merge.  A mapping gives only the keys it changes; every
other field keeps the value of the *base* it is built over: the given
``base`` object, else the field's own default in its parent (so
``attitude: {gpc: {lam: 1e-4}}`` keeps the attitude loop's N, Nu and alpha,
not the GPC block's generic defaults).  :class:`Overrides` keeps such a
partial mapping, validated, to apply over another base later (a mission's
``control:`` block over an experiment's, a ``--params`` file over both).
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Generic, Mapping, TypeVar

__all__ = ["ConfigError", "CombinationError", "field", "build", "to_mapping", "check", "Overrides",
           "field_default"]

T = TypeVar("T")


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


class CombinationError(ConfigError):
    """Values each allowed on its own, refused together (a dataclass's own rule, e.g. Nu <= N)."""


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


def _convert(value: Any, tp: Any, where: str, key: str, base: Any = None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin is Overrides:
        if isinstance(value, Overrides):
            return value
        return Overrides(args[0], value, where, key)
    if origin is typing.Union or (hasattr(types, "UnionType") and isinstance(tp, types.UnionType)):
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:   # Optional[X]: X's own error says more than "does not fit"
            return _convert(value, real[0], where, key, base)
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, key, base)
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
        return build(tp, value, where, prefix=key, base=base if isinstance(base, tp) else None)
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


def field_default(f: dataclasses.Field) -> Any:
    """The default value of dataclass field ``f`` (a fresh one for a factory); MISSING if it has none."""
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def build(cls: type, data: Mapping[str, Any] | None, where: str = "", prefix: str = "", base: Any = None):
    """Build dataclass ``cls`` from ``data``; unknown keys, wrong types and out-of-range values raise.

    Fields missing from ``data`` keep ``base``'s values (an instance of ``cls``), else their defaults;
    a nested mapping is merged the same way into the corresponding value of ``base`` or of the default.
    """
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
            under = getattr(base, name) if base is not None else field_default(f)
            value = _convert(data[name], hints[name], where, key, None if under is _MISSING else under)
            check(value, f.metadata, where, key)
            kwargs[name] = value
        elif base is not None:
            kwargs[name] = getattr(base, name)
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(where, key, "required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        if exc.where:
            raise
        raise CombinationError(where, f"{prefix}.{exc.key}" if prefix and exc.key else (exc.key or prefix),
                               exc.problem) from None
    return obj


def to_mapping(obj: Any) -> Any:
    """Plain data (dicts, lists, scalars) from a dataclass tree, suitable for YAML/JSON."""
    if isinstance(obj, Overrides):
        return to_mapping(obj.data)
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj


class Overrides(Generic[T]):
    """A partial mapping for dataclass ``T``, validated when read, applied over a base later.

    ``Overrides(cls, data, where, key)`` checks ``data`` by building ``cls`` over its defaults (so an
    unknown key or a bad value fails at load, naming the file and key); :meth:`apply` builds it over
    any ``base`` instance: the keys it gives win, every other value is the base's.  A rule between
    fields (Nu <= N) is checked where the override is applied, on the merged values: at load the
    defaults are not the base it will meet.
    """

    __slots__ = ("cls", "data", "where", "key")

    def __init__(self, cls: type, data: Mapping[str, Any] | None, where: str = "", key: str = ""):
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(where, key, f"expected a mapping, got {data!r}")
        self.cls, self.data, self.where, self.key = cls, dict(data), where, key
        try:
            build(cls, self.data, where, key)
        except CombinationError:
            pass

    def apply(self, base: T | None = None) -> T:
        return build(self.cls, self.data, self.where, self.key, base=base)

    def __eq__(self, other) -> bool:
        return isinstance(other, Overrides) and (self.cls, self.data) == (other.cls, other.data)

    def __repr__(self) -> str:
        return f"Overrides({self.cls.__name__}, {self.data!r})"

