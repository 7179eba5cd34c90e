"""Reference trajectories r(t) = (x, y, z, psi) in the paper frame (x North, y West, z Up).

Pure functions of time, shared by the in-process experiments and the
companion's missions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control import portable
from companion.control.schema import field

__all__ = ["ReferenceParams", "reference_at", "reference_series"]


@dataclass(frozen=True)
class ReferenceParams:
    """``step``: hold ``position``; ``circle``: x = cx + R cos(w t + p0), y = cy + R sin(w t + p0), z = ``position[2]``."""

    kind: str = field("step", choices=("step", "circle"))
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    psi: float = field(1.0, doc="yaw set-point, rad")
    radius: float = field(1.0, gt=0, doc="circle radius, m")
    omega: float = field(1.0, doc="circle angular rate, rad/s (sign gives the direction)")
    phase: float = field(0.0, doc="circle phase at t = 0, rad")


def reference_at(ref: ReferenceParams, t: float) -> tuple[float, float, float, float]:
    x, y, z = ref.position
    if ref.kind == "circle":
        a = ref.omega * t + ref.phase
        return x + ref.radius * math.cos(a), y + ref.radius * math.sin(a), z, ref.psi
    return x, y, z, ref.psi


def reference_series(ref: ReferenceParams, t) -> np.ndarray:
    """:func:`reference_at` over an array of times, as an (n, 4) array."""
    t = np.asarray(t, float)
    out = np.empty((t.size, 4))
    x, y, z = ref.position
    if ref.kind == "circle":
        a = ref.omega * t + ref.phase
        out[:, 0] = x + ref.radius * portable.cos(a)
        out[:, 1] = y + ref.radius * portable.sin(a)
    else:
        out[:, 0], out[:, 1] = x, y
    out[:, 2], out[:, 3] = z, ref.psi
    return out
