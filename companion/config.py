"""Configuration files: YAML read once, validated into the typed dataclasses of the schema.

The one place that reads configuration from disk (the laws and their
parameter types in :mod:`companion.control` never do).  Every error is one
line naming the file, the key path, the value and what is allowed
(:class:`companion.control.schema.ConfigError`).

Controller parameters are resolved here, once per process, from layers of
partial overrides (:class:`companion.control.schema.Overrides`), each
applied over the result of the one before::

    the paper's values (companion.control.params)
      < the airframe's design (companion/airframes/<profile>.yaml, written by ``adrc-sitl tune auto``
        for the vehicle profile the mission names or --profile gives; none for the paper profile)
      < the vehicle's own attitude loop (a vehicle config's ``attitude:``, when given)
      < the experiment's control:      (a paper experiment the mission flies)
      < the mission's control:
      < a --params file                (e.g. written by ``adrc-sitl tune auto``)

then ``--controller`` (else a layer's ``position.controller``, else the
mission's ``controller``) picks the position-loop law; a mission that flies a paper experiment uses the same law
in both loops, as the paper's comparisons do.

Set ``ADRC_SITL_TRACE_CONFIG=1`` to have every parse of a file reported on
stderr (``config: parsed PATH``); :data:`PARSES` counts them in-process.
"""
from __future__ import annotations

import functools
import os
import pathlib
import sys
from collections import Counter
from dataclasses import replace
from typing import Any, Iterable

import yaml

from companion.control.params import ControllerParams
from companion.control.schema import ConfigError, Overrides, build

__all__ = ["load_yaml", "load_mapping", "load_file", "load_overrides", "shipped_file", "PARSES",
           "resolve_control", "airframe_layers", "airframe_limits", "AIRFRAME_DIR"]

PARSES: Counter = Counter()   # resolved path -> times parsed in this process
_TRACE = bool(os.environ.get("ADRC_SITL_TRACE_CONFIG"))
# libyaml's parser where PyYAML was built with it (its wheels are), about ten times the pure-Python one's speed
# (a run plan: 14 ms -> 1.6 ms, each process parses one); the same safe constructors build the same values.
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_NESTED = "nested too deeply (no configuration needs more than a few levels)"


def load_yaml(path: str | os.PathLike) -> Any:
    """Parse a YAML file; a missing, unreadable, binary or malformed file is a one-line ConfigError."""
    p = pathlib.Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(str(p), "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "", "is a directory, not a YAML file") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror}") from None
    if b"\x00" in raw:
        raise ConfigError(str(p), "", f"binary content (NUL byte at {raw.index(0)}); expected YAML text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), "", f"not a UTF-8 text file (byte {exc.start}); expected YAML") from None
    PARSES[str(p.resolve())] += 1
    if _TRACE:
        print(f"config: parsed {p.resolve()}", file=sys.stderr, flush=True)
    try:
        return yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        loc = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        if "nesting depth" in problem:         # libyaml's limit (the pure-Python parser recurses instead)
            problem = _NESTED
        raise ConfigError(str(p), "", f"invalid YAML: {loc}{problem}") from None
    except RecursionError:
        raise ConfigError(str(p), "", f"invalid YAML: {_NESTED}") from None


def load_mapping(path: str | os.PathLike) -> dict:
    """A YAML file whose top level must be a mapping (an empty file is an empty mapping)."""
    data = load_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", f"expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_file(cls: type, path: str | os.PathLike, base: Any = None):
    """Load and validate a YAML file into dataclass ``cls`` (over ``base``, when given)."""
    return build(cls, load_mapping(path), str(path), base=base)


def load_overrides(cls: type, path: str | os.PathLike) -> Overrides:
    """A YAML file as a validated partial override of ``cls`` (e.g. a ``--params`` file)."""
    return Overrides(cls, load_mapping(path), str(path))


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


AIRFRAME_DIR = pathlib.Path(__file__).resolve().parent / "airframes"


AIRFRAME_LIMITS_FILE = AIRFRAME_DIR / "limits.yaml"


def airframe_limits(profile: str | None):
    """What the airframe of ``profile`` allows the position loop (``companion/airframes/limits.yaml``, validated as
    a mission's ``limits``), for a mission without its own; None when that airframe lists none."""
    from companion.mission import Limits          # companion.mission reads its files through this module
    data = _airframe_limits_data()
    if not profile or data.get(profile) is None:
        return None
    return build(Limits, data[profile], str(AIRFRAME_LIMITS_FILE), profile)


@functools.lru_cache(maxsize=1)
def _airframe_limits_data() -> dict:
    return load_mapping(AIRFRAME_LIMITS_FILE) if AIRFRAME_LIMITS_FILE.exists() else {}


def airframe_layers(profile: str | None, vehicle_attitude=None) -> list[Overrides | None]:
    """The two airframe layers: the shipped design for ``profile`` (None when there is none: the paper's
    values) and a vehicle config's own attitude loop (``vehicle_attitude``, a partial AttitudeLoopParams
    override or None)."""
    design = None
    if profile:
        path = AIRFRAME_DIR / f"{profile}.yaml"
        if path.exists():
            design = load_overrides(ControllerParams, path)
    own = None
    if vehicle_attitude is not None:
        own = Overrides(ControllerParams, {"attitude": vehicle_attitude.data}, vehicle_attitude.where, "attitude")
    return [design, own]


def resolve_control(layers: Iterable[Overrides | None], position_law: str | None = None,
                    default_law: str = "adrc-gpc", both_loops: bool = False) -> ControllerParams:
    """Controller parameters from the layers above (None entries skipped), resolved once.

    The position loop's law is ``position_law`` (``--controller``) if given, else the topmost layer's
    ``position.controller`` if one sets it, else ``default_law`` (the mission's ``controller``);
    ``both_loops`` gives the attitude loop the same law (a paper experiment).
    """
    params = ControllerParams()
    layered_law = None
    for layer in layers:
        if layer is not None:
            params = layer.apply(params)
            if "controller" in (layer.data.get("position") or {}):
                layered_law = params.position.controller
    law = position_law or layered_law or default_law
    params = replace(params, position=replace(params.position, controller=law))
    if both_loops:
        params = replace(params, attitude=replace(params.attitude, controller=law))
    return params
