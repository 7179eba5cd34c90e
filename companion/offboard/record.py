"""The flight record: one CSV row per control period, its metrics, and the flight's result.

``flight.csv`` has the columns :data:`ROW_NAMES` (reference, state, commands, the position ESOs' disturbance
estimates and the external-force estimate per control period, in the paper frame); :class:`FlightCsv` writes it as the
companion flies and :func:`read_flight_csv` reads it back (dropping a last
line cut short by a killed process).  :func:`flight_metrics` gives the IAE of
eq. (49) and the peak error of a record; :class:`FlightResult` is what a
flight ends with (``--result`` JSON, ``RESULT`` line).
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass

import numpy as np

from companion.metrics import AXES, error_metrics

__all__ = ["ROW_NAMES", "ROW_FORMAT", "FlightCsv", "read_flight_csv", "flight_metrics", "error_metrics",
           "percentiles", "FlightResult"]

_ESO_COLUMNS = ("z3_x", "z3_y", "z3_z")      # the position ESOs' total disturbance, m/s^2 (eq. (9)-(11); NaN: PID)
# The external force per unit mass, m/s^2, from the observer beside the loop (companion.control.external; NaN: off).
_EXTERNAL_COLUMNS = ("ext_x", "ext_y", "ext_z")
ROW_NAMES = ("t", "time_usec", "segment", "ref_x", "ref_y", "ref_z", "ref_psi", "x", "y", "z", "phi", "theta",
             "psi", "vx", "vy", "vz", "U1", "phi_d", "theta_d", "psi_d", "thrust", "saturated", *_ESO_COLUMNS,
             *_EXTERNAL_COLUMNS)
ROW_FORMAT = ",".join("%d" if n in ("time_usec", "segment", "saturated") else "%.9g" for n in ROW_NAMES) + "\n"
_REF = [ROW_NAMES.index(n) for n in ("ref_x", "ref_y", "ref_z", "ref_psi")]
_OUT = [ROW_NAMES.index(n) for n in ("x", "y", "z", "psi")]


class FlightCsv:
    """``flight.csv`` being written: the header at once, then one :data:`ROW_FORMAT` line per row."""

    def __init__(self, path, buffering: int = 1 << 16):
        self.f = open(path, "w", buffering=buffering)
        self.f.write(",".join(ROW_NAMES) + "\n")
        self.f.flush()

    def write(self, row: tuple) -> None:
        self.f.write(ROW_FORMAT % row)

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def read_flight_csv(path) -> list[tuple]:
    """Rows of a flight CSV; a last line cut short (a killed process) is dropped.  A record written before the
    ESO or the external-force columns (its header ROW_NAMES without the last of them) reads with NaN in their
    place."""
    try:
        text = pathlib.Path(path).read_text()
    except OSError:
        return []
    lines = text.split("\n")
    header = lines[0].split(",") if lines else []
    missing = len(ROW_NAMES) - len(header)
    if missing not in (0, len(_EXTERNAL_COLUMNS), len(_EXTERNAL_COLUMNS) + len(_ESO_COLUMNS)) \
            or header != list(ROW_NAMES[:len(header)]):
        return []
    pad = (math.nan,) * missing
    out = []
    n = len(header)
    for line in lines[1:]:
        vals = line.split(",")
        if len(vals) != n:
            continue
        try:
            out.append(tuple(float(v) for v in vals) + pad)
        except ValueError:
            continue
    return out


def flight_metrics(rows, T: float) -> dict:
    """IAE per axis (eq. (49), rectangle rule, as the in-process runner), peak |error|, time flown."""
    if not rows:
        nan = math.nan
        return {"iae": {a: nan for a in AXES}, "peak_error": {a: nan for a in AXES}, "duration": 0.0, "samples": 0}
    arr = np.asarray(rows, dtype=float)
    return dict(error_metrics(arr[:, _REF], arr[:, _OUT], T), duration=float(len(rows) * T), samples=int(len(rows)))


def percentiles(sorted_ns) -> dict:
    """p50, p99 and max (us) of sorted nanosecond durations."""
    n = len(sorted_ns)
    if not n:
        return {"n": 0}

    def pick(p):
        return sorted_ns[min(n - 1, int(round(p * (n - 1))))] / 1e3
    return {"n": n, "p50": pick(0.5), "p99": pick(0.99), "max": sorted_ns[-1] / 1e3}


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    completed: bool
    mission: str
    controller: str
    metrics: dict
    time_in_offboard: float
    info: dict

    def to_json(self) -> dict:
        d = {"mission": self.mission, "completed": self.completed, "exit_code": self.exit_code,
             "reason": self.reason, "controller": self.controller}
        d.update(self.metrics)
        d["time_in_offboard"] = self.time_in_offboard
        d.update(self.info)
        return d
