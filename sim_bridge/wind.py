"""Wind as a multirotor flies in it: a mean wind, a discrete 1-cosine gust and Dryden turbulence.

The three add up to the air's velocity (NED, m/s), sampled once a step (:meth:`Wind.step`; the vehicle steps it
once a control period and holds it over the physics steps); the
rigid body's drag acts through it (:mod:`sim_bridge.rotorcraft`: body drag and rotor drag on the velocity
relative to the air), as gz-sim's wind reaches PX4's x500 through MulticopterMotorModel's rotor drag.

* **Mean wind**: ``speed`` m/s blowing from ``direction`` degrees (clockwise from north: where it comes
  from, as a weather report gives it).
  A ground station changes it in flight through the parameters ``SIH_WIND_N`` / ``SIH_WIND_E`` as on PX4's SIH
  (``simulator_sih``: the speeds of the wind from the north and from the east; :meth:`Wind.set_mean`).
* **1-cosine gust** (``gust``): U(t) = (U_m / 2) (1 - cos(2 pi (t - t0) / d)) for t0 <= t <= t0 + d, the
  discrete gust of CS-25.341 (a rise and a decay over d seconds), amplitude U_m from its own direction.
* **Dryden turbulence** (``turbulence: light | moderate | severe``), MIL-F-8785C 3.7.2 / MIL-HDBK-1797
  low-altitude forms (h < 1000 ft, h in feet): sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w /
  (0.177 + 0.000823 h)^0.4, L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2, with W20 (the wind at
  20 ft = 6 m) 15, 30 and 45 kt for light, moderate and severe.  The forming filters at airspeed V:
  H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s), H_v(s) = sigma_v sqrt(L_v / (pi V))
  (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2, H_w likewise with L_w and sigma_w.  u lies along the
  mean wind, v across it (to its right), w down.  V is the mean wind's speed, at least 1 m/s (a hovering
  vehicle's airspeed is the wind's); h is ``altitude`` (default 6 m, the 20 ft the intensities are given
  at), fixed over a flight.

Discrete forms: u is the first-order Gauss-Markov process sampled exactly (x <- a x + sigma sqrt(1 - a^2) n,
a = exp(-dt V / L)), whatever the step; v and w pass white noise held over a step through exact
first-order sections, within O(dt V / L) of the filter's variance (L / V >= 1.2 s at 6 m and 5 m/s against
a 1 ms step: under 0.1 %).  All three start in their stationary distributions (no warm-up).  The noise comes from its own stream of ``seed`` (:mod:`sim_bridge.streams`), so a flight's wind is
the same on every machine and independent of the sensor noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


from companion.control.schema import field
from sim_bridge.streams import WIND, stream

__all__ = ["GustParams", "WindParams", "Wind", "TURBULENCE_W20", "WIND_PARAMS", "NO_AIRSPEED", "NO_AIRSPEED_LIVE",
           "dryden_scales"]

KNOT = 0.514444                    # m/s
FOOT = 0.3048                      # m
_SQRT3 = math.sqrt(3.0)
WIND_PARAMS = ("SIH_WIND_N", "SIH_WIND_E")   # the vehicle's parameters of the mean wind (PX4 SIH's names)
NO_AIRSPEED = ("the paper's eq. (1) has no airspeed for a wind to act through: wind needs a rotor airframe "
               "(profile.airframe, e.g. profile x500)")
NO_AIRSPEED_LIVE = "wind needs a rotor airframe, e.g. x500"   # a refused set's STATUSTEXT, after the name (50 chars)
TURBULENCE_W20 = {"light": 15 * KNOT, "moderate": 30 * KNOT, "severe": 45 * KNOT}   # MIL-F-8785C, m/s


@dataclass(frozen=True)
class GustParams:
    amplitude: float = field(0.0, ge=0, le=100, doc="U_m, m/s: the gust's peak")
    direction: float = field(0.0, ge=-360, le=360, doc="deg, where it comes from, clockwise from north")
    start: float = field(0.0, ge=0, doc="s after the vehicle starts")
    duration: float = field(2.0, gt=0, le=600, doc="d, s: the gust's rise and decay")


@dataclass(frozen=True)
class WindParams:
    speed: float = field(0.0, ge=0, le=100, doc="mean wind, m/s")
    direction: float = field(0.0, ge=-360, le=360, doc="deg, where the mean wind comes from, clockwise from north")
    turbulence: str = field("none", choices=("none", *TURBULENCE_W20),
                            doc="Dryden intensity (MIL-F-8785C low altitude: W20 15 / 30 / 45 kt)")
    altitude: float = field(6.0, gt=0, le=300, doc="m, the height the turbulence scales are taken at")
    gust: GustParams | None = field(None, doc="a 1-cosine gust; null: none")
    seed: int = field(0, ge=0, doc="the turbulence's own seed")

    @property
    def mean_from(self) -> tuple[float, float]:
        """The mean wind as PX4's SIH_WIND_N / SIH_WIND_E give it: the speeds (m/s) from the north and the east."""
        a = math.radians(self.direction)
        return self.speed * math.cos(a), self.speed * math.sin(a)

    @property
    def calm(self) -> bool:
        return self.speed == 0.0 and self.turbulence == "none" and (self.gust is None or self.gust.amplitude == 0)


def dryden_scales(turbulence: str, altitude: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """((sigma_u, sigma_v, sigma_w) m/s, (L_u, L_v, L_w) m) of MIL-F-8785C's low-altitude Dryden model."""
    h = max(altitude / FOOT, 10.0)                 # ft; the model is given from 10 ft up
    sw = 0.1 * TURBULENCE_W20[turbulence]
    k = 0.177 + 0.000823 * h
    su = sw / k ** 0.4
    lu = h / k ** 1.2 * FOOT
    return (su, su, sw), (lu, lu, h * FOOT)


def _from(direction_deg: float) -> tuple[float, float]:
    """The (north, east) unit vector a wind from ``direction_deg`` blows along."""
    a = math.radians(direction_deg)
    return -math.cos(a), -math.sin(a)


class Wind:
    """The air's velocity over a flight, one step ``dt`` at a time (the vehicle's control period; pure but for its
    seeded noise)."""

    def __init__(self, params: WindParams, dt: float):
        self.params = p = params
        self.dt = float(dt)
        self.t = 0.0
        self._mean_dir = _from(p.direction)
        from_n, from_e = p.mean_from
        self.mean = (-from_n, -from_e)           # the mean wind's velocity (north, east), m/s
        self._gust_dir = _from(p.gust.direction) if p.gust is not None else (0.0, 0.0)
        self._turbulent = p.turbulence != "none"
        self.velocity = self._deterministic(0.0)
        self.turbulence = (0.0, 0.0, 0.0)        # the turbulent part of the last step's velocity
        if self._turbulent:
            (su, sv, sw), (lu, lv, lw) = dryden_scales(p.turbulence, p.altitude)
            V = max(p.speed, 1.0)
            self._rng = stream(p.seed, WIND)            # its own stream (sim_bridge.streams)
            self._a_u = math.exp(-self.dt * V / lu)
            self._g_u = su * math.sqrt(1.0 - self._a_u * self._a_u)
            # v and w: sigma (1 + sqrt3 tau s) / (1 + tau s)^2 driven by white noise of intensity tau (its output
            # variance sigma^2), held over dt (variance tau / dt a sample), written as
            # [sqrt3 + (1 - sqrt3) / (1 + tau s)] / (1 + tau s): two first-order sections x0, x1.
            self._vw = []
            self._x = []
            for sigma, L in ((sv, lv), (sw, lw)):
                tau = L / V
                self._vw.append((math.exp(-self.dt / tau), sigma * math.sqrt(tau / self.dt)))
                # Start in the stationary distribution: var x0 = sigma^2 / 2, cov = var x1 = sigma^2 / 4.
                n0, n1 = self._rng.standard_normal(2).tolist()
                x0 = sigma / math.sqrt(2.0) * n0
                self._x.append([x0, 0.5 * x0 + sigma / math.sqrt(8.0) * n1])
            self._u = su * float(self._rng.standard_normal())
            self._z, self._k = [], 0

    def set_mean(self, from_north: float, from_east: float) -> None:
        """A new mean wind from the next step on, as PX4's SIH takes SIH_WIND_N / SIH_WIND_E: the speeds (m/s) of
        the wind blowing *from* the north and *from* the east.  The gust and the turbulence keep what they were
        configured with (the turbulence its scales and axes, which depend on the configured mean)."""
        if not (math.isfinite(from_north) and math.isfinite(from_east)):
            raise ValueError(f"wind ({from_north!r}, {from_east!r}) is not finite")
        self.mean = (-float(from_north), -float(from_east))

    def _deterministic(self, t: float) -> tuple[float, float, float]:
        p = self.params
        n, e = self.mean
        g = p.gust
        if g is not None and g.start <= t <= g.start + g.duration:
            u = 0.5 * g.amplitude * (1.0 - math.cos(2.0 * math.pi * (t - g.start) / g.duration))
            n += u * self._gust_dir[0]
            e += u * self._gust_dir[1]
        return n, e, 0.0

    def step(self) -> tuple[float, float, float]:
        """The air's velocity (north, east, down) over the next step; advances the clock by dt."""
        n, e, d = self._deterministic(self.t)
        if self._turbulent:
            if self._k == len(self._z):
                self._z = self._rng.standard_normal((1024, 3)).tolist()   # drawn in blocks of 1024 steps
                self._k = 0
            z = self._z[self._k]
            self._k += 1
            self._u = self._a_u * self._u + self._g_u * z[0]
            out = []
            for (a, gain), x, zi in zip(self._vw, self._x, z[1:]):
                x[1] = a * x[1] + (1.0 - a) * x[0]          # the second section holds x0 over the step too
                x[0] = a * x[0] + (1.0 - a) * gain * zi
                out.append(_SQRT3 * x[0] + (1.0 - _SQRT3) * x[1])
            u, v, w = self._u, out[0], out[1]
            cn, ce = self._mean_dir if self.params.speed > 0 else (1.0, 0.0)
            # u along the mean wind, v to its right (north-east-down: right of (cn, ce) is (-ce, cn)), w down
            tn, te = cn * u - ce * v, ce * u + cn * v
            self.turbulence = (tn, te, w)
            n, e, d = n + tn, e + te, d + w
        self.velocity = (n, e, d)
        self.t += self.dt
        return self.velocity
