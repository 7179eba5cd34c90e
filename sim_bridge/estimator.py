"""The state a flight stack's estimator publishes: late, noisy, its position at a GPS's rate.

What the vehicle sends (ODOMETRY and the ground station's streams: :meth:`sim_bridge.vehicle.core.Vehicle.
published_state`) is not the truth but an estimator's output.  :class:`EstimatorModel` makes it so from the
vehicle's state (pure but for its own seeded noise):

* ``latency``: the published state is the state this long ago (whole control periods), as an EKF's output lags
  its fused sensors (PX4's EKF2 predicts over its fusion-time horizon, ``EKF2_*_DELAY`` 10-200 ms; its
  output predictor brings the estimate back to the present, but the companion reads it over a link);
* ``position_rate``: the position changes only at this rate (a GPS's 5-10 Hz), held in between; 0: every period;
* ``position_noise``, ``velocity_noise``, ``attitude_noise``: errors (std, per axis) on each new position, and on
  the velocity and attitude every period; white (a new draw each sample) with ``noise_time`` 0, else each a
  first-order Gauss-Markov process of that correlation time, as EKF2's output predictor leaves its estimate: it
  propagates the IMU forward from the fusion horizon and pulls the result toward the fused state through a
  complementary filter of time constants ``EKF2_TAU_POS`` and ``EKF2_TAU_VEL`` (0.25 s by default), so what
  reaches the controllers is the filter's error low-passed by that time constant, not a per-sample jitter;
* ``position_drift`` with ``drift_time``: a position bias that wanders as a first-order Gauss-Markov process
  (std ``position_drift``, correlation time ``drift_time``), the slow error of a GNSS-aided estimate.

Off by default (every value 0): the paper's profile sees the state as it is (plus the paper's measurement
noise, :class:`sim_bridge.dynamics.NoiseParams`), and so do the paper's experiments flown on another profile
(they define their own measurement: :func:`sim_bridge.launch.plan.plan_from_args`).  The realistic and x500
profiles publish EKF2's output as it reaches a controller (their ``conditions.estimator``):

* colored by ``noise_time`` 0.25 s, EKF2_TAU_VEL = EKF2_TAU_POS, the output predictor's complementary filters;
* sized by the IMU's noise integrated over that time constant at EKF2's defaults and update period
  (EKF2_ACC_NOISE 0.35 m/s^2, EKF2_GYR_NOISE 0.015 rad/s, EKF2_PREDICT_US 10 ms): velocity 0.35 sqrt(0.01 *
  0.25 / 2) = 0.012 m/s, position 0.012 * 0.25 / sqrt(2) = 0.002 m, attitude 0.015 sqrt(0.01 * 0.25 / 2) = 0.5 mrad;
* not late: the output predictor brings the estimate to the present (EKF2_*_DELAY is compensated), and what
  a link to a companion adds is the link's (a mission's ``latency``, or ``adrc-sitl netem``);
* without the slow error of GNSS aiding (``position_drift``): the vehicle follows its estimate, and a mission
  is judged on it.

The vehicle's own loops fly on the undelayed measurement, as PX4's controllers read the estimator's output
predictor.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


from companion.control.schema import field
from sim_bridge.streams import ESTIMATOR, stream

__all__ = ["EstimatorParams", "EstimatorModel"]


@dataclass(frozen=True)
class EstimatorParams:
    latency: float = field(0.0, ge=0, le=1.0, doc="s the published state lags the vehicle's (whole control periods)")
    position_rate: float = field(0.0, ge=0, le=1000, doc="Hz of new positions (a GPS's 5-10); 0: every period")
    position_noise: float = field(0.0, ge=0, le=10, doc="m, std of each new position's error per axis")
    velocity_noise: float = field(0.0, ge=0, le=10, doc="m/s, std per axis, every period")
    attitude_noise: float = field(0.0, ge=0, le=0.5, doc="rad, std per angle, every period")
    noise_time: float = field(0.0, ge=0, le=60, doc="s, the correlation time of the three errors above (EKF2_TAU_POS "
                                                 "/ _VEL); 0: white, a new draw each sample")
    position_drift: float = field(0.0, ge=0, le=10, doc="m, std of a wandering position bias per axis")
    drift_time: float = field(30.0, gt=0, le=3600, doc="s, the bias's correlation time")
    seed: int = field(0, ge=0, doc="the estimator errors' own seed")

    @property
    def ideal(self) -> bool:
        return (self.latency == 0 and self.position_rate == 0 and self.position_noise == 0 and self.velocity_noise == 0
                and self.attitude_noise == 0 and self.position_drift == 0)


class EstimatorModel:
    """One period at a time: :meth:`step` takes the vehicle's (pose, velocity, rates) and returns the published
    ones (paper frame: pose x, y, z, phi, theta, psi; velocity; Euler rates)."""

    def __init__(self, params: EstimatorParams, T: float):
        self.params = p = params
        self.T = float(T)
        self.delay = int(round(p.latency / self.T))
        if abs(self.delay * self.T - p.latency) > 1e-9:
            raise ValueError(f"estimator.latency {p.latency} is not a whole number of control periods of {self.T} s")
        self._past: deque = deque(maxlen=self.delay + 1)
        self._every = 1 if p.position_rate == 0 else max(1, int(round(1.0 / (p.position_rate * self.T))))
        self._rng = stream(p.seed, ESTIMATOR)       # its own stream (sim_bridge.streams)
        self._k = 0
        self._held = None
        self._a = math.exp(-self.T / p.drift_time)
        self._bias = [p.position_drift * float(z) for z in self._rng.standard_normal(3)] if p.position_drift else \
            [0.0, 0.0, 0.0]
        # colored errors (noise_time > 0): position, attitude, velocity, each started in its stationary law
        self._c = math.exp(-self.T / p.noise_time) if p.noise_time else 0.0
        self._sigma = (p.position_noise,) * 3 + (p.attitude_noise,) * 3 + (p.velocity_noise,) * 3
        self._err = [s * float(z) for s, z in zip(self._sigma, self._rng.standard_normal(9))] if p.noise_time else None

    def step(self, pose, velocity, rates):
        p = self.params
        self._past.append((tuple(pose), tuple(velocity), tuple(rates)))
        pose, velocity, rates = self._past[0]        # the state `delay` periods ago (the oldest until it fills)
        z = self._rng.standard_normal(9).tolist()
        if p.position_drift:
            g = p.position_drift * math.sqrt(1.0 - self._a * self._a)
            self._bias = [self._a * b + g * zi for b, zi in zip(self._bias, z[6:9])]
        e = self._errors(z)        # position, attitude, velocity (None: no velocity error) errors of this sample
        if self._held is None or self._k % self._every == 0:
            self._held = tuple(pose[i] + e[0][i] + self._bias[i] for i in range(3))
        self._k += 1
        att = tuple(pose[3 + i] + e[1][i] for i in range(3))
        vel = tuple(velocity) if e[2] is None else tuple(v + ev for v, ev in zip(velocity, e[2]))
        return (*self._held, *att), vel, tuple(rates)

    def _errors(self, z):
        """This sample's (position, attitude, velocity) errors from its draws ``z``: white, sigma times a draw;
        colored (``noise_time`` > 0), each one period further along its Gauss-Markov process (e <- c e + sigma
        sqrt(1 - c^2) w, c = exp(-T / noise_time)).  The velocity's draws come after ``z``, and only with an error."""
        p = self.params
        if self._err is None:
            vel = [p.velocity_noise * w for w in self._rng.standard_normal(3).tolist()] if p.velocity_noise else None
            return [p.position_noise * w for w in z[0:3]], [p.attitude_noise * w for w in z[3:6]], vel
        c = self._c
        g = math.sqrt(1.0 - c * c)
        w = z[0:6] + self._rng.standard_normal(3).tolist()
        self._err = e = [c * ei + g * s * wi for ei, s, wi in zip(self._err, self._sigma, w)]
        return e[0:3], e[3:6], e[6:9]
