"""What the position loop commands goes through before it moves the vehicle: the inner loop's channels.

The paper designs its position loop for an ideal inner loop (the position plant of eq. (30) alone).  On a
real flight stack the horizontal command becomes a tilt set-point that the attitude loop follows with its
own dynamics, and the vertical one a thrust set-point that the rotors follow with theirs.  ``tune auto
--inner-loop`` puts these channels into the position templates (:class:`companion.tuning.spec.InnerChannel`,
:func:`companion.tuning.models.inner_zoh_plant`):

* ``own``: the ideal inner loop (no channels), the paper's;
* ``attitude``: the companion's own attitude loop, the one ``--params`` gives (:func:`attitude_channels`);
* ``px4``: PX4's loops on the airframe, linearized at hover (:func:`px4_channels`);
* ``MODEL.yaml``: channels from a file of the same shape (``channels: [{name, num, den, delay, b}, ...]``).

:func:`px4_channels` linearizes :mod:`companion.control.px4` on the airframe of :mod:`companion.airframe`:
per tilt axis the rotors' first-order lag M(s) = 1 / (tau s + 1) (tau the mean of up and down), the body
k / (J s) with k the torque per unit of normalized torque at hover (the allocator's mix times the rotors'
thrust slope 2 k_f w_h (w_max - w_min)), the gyro's second-order Butterworth, the D term's first-order
filter, the rate PID with feed-forward, and the attitude P: tilt / tilt set-point =
K R / (s + K R) with R the closed rate loop.  The vertical channel is M(s) with the thrust's slope at
hover as its gain (thrust is quadratic in the command, the companion's scaling linear: b_z > 1).  Each
channel's gain range spans the mass +-20 % flown with the nominal MPC_THR_HOVER (a lighter vehicle tilts
more per commanded acceleration: b 0.89..1.15 on the x500).  The delays span one to two inner-loop ticks.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, replace

import numpy as np

from companion.airframe import Airframe, load_airframe
from companion.config import load_mapping
from companion.control.px4 import Allocator, Px4InnerParams
from companion.control.schema import ConfigError, build, field

from .spec import InnerChannel

__all__ = ["InnerLoopModel", "px4_channels", "attitude_channels", "inner_loop_model", "check_tau_spread",
           "load_inner_model", "channel_response"]

@dataclass(frozen=True)
class InnerLoopModel:
    """The channels a position design is made against (a file written by ``identify``, or given by hand)."""

    name: str = field("inner loop")
    channels: tuple[InnerChannel, ...] = field((), doc="tilt axes and thrust; empty: an ideal inner loop")


def load_inner_model(path: str | pathlib.Path) -> InnerLoopModel:
    return build(InnerLoopModel, load_mapping(path), str(path))


def _pmul(*ps):
    out = np.array([1.0])
    for p in ps:
        out = np.polymul(out, p)
    return out


def px4_channels(airframe: Airframe, params: Px4InnerParams = Px4InnerParams(), rate: float = 1000.0,
                 g: float = 9.8, mass_range: float = 0.2, tau_spread: float = 0.0) -> tuple[InnerChannel, ...]:
    """Roll, pitch and thrust channels of PX4's inner loops on ``airframe`` (see the module docstring); with
    ``tau_spread`` s > 0, each channel three times, its rotors' time constant times 1 - s, 1 and 1 + s (the
    templates' plants are their union: rotors as ``montecarlo --tau-spread`` draws them)."""
    if tau_spread:
        out = []
        for f in (1.0 - tau_spread, 1.0, 1.0 + tau_spread):
            frame = replace(airframe, time_constant_up=airframe.time_constant_up * f,
                            time_constant_down=airframe.time_constant_down * f)
            out += px4_channels(frame, params, rate, g, mass_range)
        return tuple(out)
    if airframe.model != "rotors":
        raise ConfigError("", "--airframe", f"{airframe.name!r} is model {airframe.model}: PX4's inner loops need a "
                          "rotor airframe")
    slope = airframe.thrust_slope(airframe.hover_throttle(g))    # N per unit of motor command, per rotor
    mix = Allocator(airframe.allocator_effectiveness).mix          # n x 4
    B = np.asarray(airframe.effectiveness, float)                  # moments per rotor thrust
    tau = 0.5 * (airframe.time_constant_up + airframe.time_constant_down)
    M = ([1.0], [tau, 1.0])
    wg = 2 * math.pi * params.imu_gyro_cutoff
    wd = 2 * math.pi * params.imu_dgyro_cutoff
    nFg, dFg = ([wg * wg], [1.0, math.sqrt(2) * wg, wg * wg]) if params.imu_gyro_cutoff > 0 else ([1.0], [1.0])
    dt = 1.0 / rate
    tilt_b, thrust_b = _gains_over_mass(airframe, g, mass_range)
    out = []
    gains = params.rate_gains()
    katt = (params.mc_roll_p, params.mc_pitch_p)
    for axis, name in ((0, "roll"), (1, "pitch")):
        k = float(B[axis] @ (slope * mix[:, axis]))                  # N m per unit normalized torque
        kp, ki, kd, kff = gains[axis]
        nP, dP = [k / airframe.inertia[axis]], _pmul(M[1], [1.0, 0.0])
        if params.imu_dgyro_cutoff > 0:
            nCfb = np.polyadd(np.polyadd(_pmul([kp, 0.0], [1.0, wd]), _pmul([ki], [1.0, wd])), [kd * wd, 0.0, 0.0])
            dCfb_over_s = [1.0, wd]
        else:
            nCfb, dCfb_over_s = [kd, kp, ki], [1.0]
        nCff = [kp + kff, ki]
        # R = P C_ff / (1 + P F_g C_fb), the s of C_ff's and C_fb's denominators cancelled
        nR = _pmul(nP, nCff, dFg, dCfb_over_s)
        dR = np.polyadd(_pmul(dP, dFg, dCfb_over_s, [1.0, 0.0]), _pmul(nP, nFg, nCfb))
        Ka = katt[axis]
        num = Ka * nR
        den = np.polyadd(_pmul([1.0, 0.0], dR), Ka * nR)
        num, den = num / den[-1], den / den[-1]
        out.append(InnerChannel(name=name, num=tuple(num.tolist()), den=tuple(den.tolist()), delay=(dt, 2 * dt),
                                b=tilt_b))
    out.append(InnerChannel(name="thrust", num=tuple(M[0]), den=tuple(M[1]), delay=(dt, 2 * dt), b=thrust_b))
    return tuple(out)


def attitude_channels(attitude, plant, T: float, band: tuple[float, float] = (0.1, 30.0),
                      lines: int = 36) -> tuple[InnerChannel, ...]:
    """Roll and pitch as the companion's own attitude loop ``attitude`` (an AttitudeLoopParams, ADRC-GPC) flies
    them on the nominal plant of ``plant`` (an AttitudePlantSet; a = k_f / J at Table 1's values, the set's b
    at its middle): the exact sampled closed loop, reference -> attitude (:func:`companion.tuning.models.
    closed_loop`: the ZOH plant, the discrete ESO, eq. (12), the GPC law), at ``lines`` log-spaced
    frequencies over ``band`` rad/s, fitted as ``identify`` fits a flight (second order and a delay,
    :func:`companion.identify.fit_response`; the fit's error widens the gain and delay ranges,
    :func:`companion.identify.channels_of`).  The thrust channel is ideal: the companion's thrust command
    is the thrust (eq. (2)).  So a position design can be checked against the loop it really commands, not
    the ideal one the paper assumes; the cascade ratio stood for that separation."""
    from companion.identify import channels_of, fit_response
    from .cascade import design_of
    from .models import closed_loop, siso_response

    if attitude.controller != "adrc-gpc":
        raise ConfigError("", "--inner-loop", f"attitude needs an adrc-gpc attitude loop in --params, got "
                          f"{attitude.controller}")
    b = 0.5 * (plant.b[0] + plant.b[1])
    A, B = closed_loop(design_of(attitude, T), [attitude.eso.omega_o], [plant.nominal_a], b, attitude.eso.b0,
                       attitude.eso.discretization, attitude.gpc.feedback)
    y = np.zeros((1, A.shape[-1]))
    y[0, 0] = 1.0                                   # the loop's output, the attitude: its state 0
    w = np.logspace(math.log10(band[0]), math.log10(band[1]), lines)
    fit = fit_response(w, siso_response(A, B, y, np.zeros(1), w, T)[0], 2)
    roll_pitch = [build(InnerChannel, dict(ch, name=axis)) for axis in ("roll", "pitch")
                  for ch in channels_of({axis: fit})]
    return tuple(roll_pitch) + (InnerChannel(name="thrust"),)


def _gains_over_mass(airframe: Airframe, g: float, mass_range: float):
    """(tilt b range, thrust b range) over a true mass within +-mass_range of the airframe's, flown with its
    nominal hover command as MPC_THR_HOVER: the companion scales thrust by the nominal hover, so a lighter
    vehicle hovers at a smaller U1 (its tilt gains g / U1 > 1) and has a steeper thrust slope per U1."""
    hover = airframe.hover_throttle(g)
    tilt, thrust = [], []
    for f in (1 - mass_range, 1.0, 1 + mass_range):
        heavier = replace(airframe, mass=airframe.mass * f)
        u_h = heavier.hover_throttle(g)
        tilt.append(hover / u_h)                                  # g / U1 at hover, U1 = u_h g / hover
        thrust.append(len(airframe.rotors) * heavier.thrust_slope(u_h) * (hover / g) / heavier.mass)  # d(accel)/d(U1)
    return (min(tilt), max(tilt)), (min(thrust), max(thrust))


def check_tau_spread(which: str | None, tau_spread: float) -> None:
    """``--tau-spread`` spreads the rotors of PX4's channels: with any other inner loop, one line."""
    if tau_spread and which != "px4":
        raise ConfigError("", "--tau-spread", "needs --inner-loop px4: it spreads the rotors' time constant of "
                          "PX4's channels")


def inner_loop_model(which: str, airframe: str | None, rate: float = 1000.0, g: float = 9.8,
                     params: Px4InnerParams | None = None, tau_spread: float = 0.0,
                     attitude=None) -> InnerLoopModel:
    """``--inner-loop own|attitude|px4|MODEL.yaml`` for ``--airframe NAME|FILE`` (``tau_spread``: px4's only;
    ``attitude``: (AttitudeLoopParams, AttitudePlantSet, T), the companion's attitude loop, attitude's)."""
    check_tau_spread(which, tau_spread)
    if which == "own":
        return InnerLoopModel("own")
    if which == "attitude":
        if attitude is None:
            raise ConfigError("", "--inner-loop", "attitude needs the attitude loop (--params) and its plant")
        return InnerLoopModel("attitude", attitude_channels(*attitude))
    if which == "px4":
        if airframe is None:
            raise ConfigError("", "--inner-loop", "px4 needs --airframe (the airframe PX4's loops fly)")
        return InnerLoopModel("px4", px4_channels(load_airframe(airframe), params or Px4InnerParams(), rate, g,
                                                  tau_spread=tau_spread))
    if pathlib.Path(which).suffix in (".yaml", ".yml") or pathlib.Path(which).exists():
        return load_inner_model(which)
    raise ConfigError("", "--inner-loop", f"{which!r}: allowed own, attitude, px4 or a model .yaml file")


def channel_response(ch: InnerChannel, w) -> np.ndarray:
    """H(jw) of a channel with its smallest delay (exact, not Pade)."""
    s = 1j * np.asarray(w, float)
    return np.polyval(ch.num, s) / np.polyval(ch.den, s) * np.exp(-s * ch.delay[0])
