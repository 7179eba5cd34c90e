"""The x500's own inner-loop response, measured by a sine sweep of the vehicle (shared by the x500 tests)."""
from __future__ import annotations

import functools
import math

import numpy as np

from companion.airframe import load_airframe
from companion.control.px4 import InnerLoops, Px4InnerParams
from mavlink_defs import frames
from sim_bridge.rotorcraft import RotorcraftDynamics, fly_inner_loops


@functools.lru_cache(maxsize=None)
def sweep(w: float, params=Px4InnerParams(), amp: float = 0.05):
    """Measured tilt / tilt set-point (roll, pitch) of the nonlinear vehicle at w rad/s, hovering."""
    a = load_airframe("x500")
    dyn = RotorcraftDynamics(a, 9.8, 0.001)
    dyn.reset((0.0, 0.0, 10.0))
    dyn.w = [a.rotor_speed(a.hover_throttle(9.8))] * 4
    loops = InnerLoops(params, a.allocator_effectiveness, 1000.0)
    loops.reset()
    T, h = 0.005, a.hover_throttle(9.8)
    n = int(round((4 * 2 * math.pi / w + 2.0) / T))
    ref, out = np.empty(n), np.empty((n, 2))
    for k in range(n):
        r = amp * math.sin(w * k * T)
        fly_inner_loops(dyn, loops, frames.euler_to_quaternion(r, r, 0.0), h, T)
        ref[k] = r
        out[k] = frames.quaternion_to_euler(dyn.q)[:2]
    t = np.arange(n) * T
    sel = t >= t[-1] - 4 * 2 * math.pi / w
    E = np.exp(-1j * w * t[sel])
    return (out[sel] * E[:, None]).sum(axis=0) / (ref[sel] * E).sum()


