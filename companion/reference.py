"""Reference trajectories r(t) = (x, y, z, psi) in the paper frame (x North, y West, z Up).

Pure functions of time, shared by the in-process experiments and the
companion's missions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.schema import field

__all__ = ["ReferenceParams", "reference_at"]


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
