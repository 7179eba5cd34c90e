"""Limits the QFT bounds do not see: actuator authority, time-scale separation, noise reaching the command.

The paper tunes each loop alone against its own bounds, eq. (38)-(47), with an ideal actuator.  On a real
airframe the attitude loop is the actuator of the position loop, and its own actuator (the rotors) is limited.
Three specifications cover that, each evaluated per frequency on the exact sampled loop (plant with a
zero-order hold, the discrete ESO, the GPC law; :func:`companion.tuning.models.sampled_response`) for every
template plant, worst case over the template:

* **actuator** (per loop, ``qft.actuator``): the reference -> plant input path
  u / r = G_u C F_p / (1 + C P_s) times the largest reference amplitude |R(jw)| the loop is given stays
  within the authority u_max.  For the paper's attitude design (lambda = 1e-9) |u / r| reaches 2.6e4 at
  150 rad/s: a 0.2 rad tilt step asks for thousands of rad/s^2 against about 8.
* **cascade** (``cascade.ratio``): the attitude loop's gain crossover (|C P_s| = 1, the lowest over its
  template) at least ``ratio`` times the position loop's (the highest over its template): the inner loop
  must be faster than the outer one for the outer design, made for an ideal attitude, to hold.
* **noise_command** (``cascade.noise_command``): position measurement noise n -> position loop input
  u_p = (N_u - G_u C N_f / (1 + C P_s)) n -> desired tilt u_p / g (eq. (5), small angles) -> the tilt
  set-point filter F (``position.tilt_filter``, :class:`companion.control.shaping.TiltFilter`) -> attitude
  input through the attitude loop's u / r:  u_att / n = (u_p / n) F (u / r)_att / g.  Per frequency, |u_att / n| <= the cap.  This is the path by which the
  paper's Table 3 noise (3 mm) becomes a desired roll of 0.26 rad standard deviation and U2 of 5560 rad/s^2:
  no per-loop check covers it, because the attitude loop's high reference gain multiplies the position loop's
  noise gain.

The templates are the loops' own (:func:`companion.tuning.qft.make_templates`), so a spec's ``qft.input_gain``
(the plant gain b = m_nom / m, J_nom / J uncertain) reaches all three checks: with it the realistic pair's
noise-to-command peak rises from 617 to 664 (rad/s^2)/m and its crossover ratio falls from 3.04 to 2.31.

Every function takes the controller responses of many candidates at once, C and F_p (n, F), so the search
(:mod:`companion.tuning.autotune`) and the check of one design share them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control.gpc import design_gpc
from companion.control.shaping import tilt_filter_response

from .models import C_response, Fp_response
from .qft import Templates, make_templates, noise_to_input

__all__ = [
    "LimitCheck", "AttitudeSide", "limit_frequencies", "cascade_frequencies", "reference_to_input",
    "crossover", "actuator_margins", "loop_templates", "attitude_side", "position_limit_margins",
    "limit_checks", "design_of",
]



def limit_frequencies(T: float, points: int, lo: float = 0.1) -> np.ndarray:
    """Log-spaced frequencies from ``lo`` to just below the Nyquist frequency pi / T."""
    return np.geomspace(lo, 0.999 * np.pi / T, points)


def cascade_frequencies(T: float, points: int) -> np.ndarray:
    """The grid of the cascade and noise_command checks (crossovers are interpolated on it)."""
    return limit_frequencies(T, points, 0.05)
def reference_to_input(C, Fp, t: Templates) -> np.ndarray:
    """|u / r| (n, F, K): reference -> plant input of the closed loop, templates made with ``noise=True``."""
    C = np.asarray(C, complex)[..., None]
    Fp = np.asarray(Fp, complex)[..., None]
    return np.abs(t.Gu * C * Fp / (1.0 + C * t.Ps))


def crossover(C, t: Templates, worst: str) -> np.ndarray:
    """The gain crossover of L = C P_s per candidate (n,), rad/s: the last frequency of the grid where
    |L| >= 1, log-interpolated to |L| = 1; ``worst`` "max" (highest over the template) or "min" (lowest).

    0 when |L| < 1 everywhere; the top of the grid when |L| >= 1 there.
    """
    C = np.asarray(C, complex)
    L = np.log(np.abs(C[..., None] * t.Ps))                       # (n, F, K)
    w = np.log(t.omega)
    above = L >= 0.0
    F = w.size
    rev = above[:, ::-1, :]
    any_above = rev.any(axis=1)
    i = F - 1 - np.argmax(rev, axis=1)                           # (n, K) last index with |L| >= 1
    j = np.minimum(i + 1, F - 1)
    Li = np.take_along_axis(L, i[:, None, :], axis=1)[:, 0, :]
    Lj = np.take_along_axis(L, j[:, None, :], axis=1)[:, 0, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where((j > i) & (Li > Lj), Li / (Li - Lj), 0.0)
    wc = np.exp(w[i] + frac * (w[j] - w[i]))
    wc = np.where(any_above, wc, 0.0)
    return wc.max(axis=1) if worst == "max" else wc.min(axis=1)


def actuator_margins(C, Fp, t: Templates, spec) -> np.ndarray:
    """dB slack (n, F) of max_k |R u / r| <= u_max (``spec`` an ActuatorSpec with u_max > 0)."""
    ur = reference_to_input(C, Fp, t).max(axis=-1) * spec.reference.magnitude(t.omega)
    with np.errstate(divide="ignore"):
        return 20 * np.log10(spec.u_max) - 20 * np.log10(ur)


def loop_templates(tuning, lp, interval, T: float, omega) -> Templates:
    """The sampled noise templates of a loop (its parameters ``lp``) at ``omega``."""
    return make_templates(tuning, lp.eso.omega_o, interval, T, omega=omega, b0=lp.eso.b0,
                          discretization=lp.eso.discretization, feedback=lp.gpc.feedback, noise=True)


@dataclass(frozen=True)
class AttitudeSide:
    """What the position loop's limits need of a given attitude loop, on the cascade grid."""

    crossover: float                 # rad/s, lowest over the attitude template
    reference_gain: np.ndarray       # (F,) max over the template of |u_att / r_att|


def attitude_side(design, t: Templates) -> AttitudeSide:
    """The attitude loop ``design`` on its templates ``t`` (the cascade grid, ``noise=True``)."""
    w = t.omega
    C = C_response(design, w)[None]
    return AttitudeSide(float(crossover(C, t, "min")[0]),
                        reference_to_input(C, Fp_response(design, w)[None], t)[0].max(axis=-1))


def position_limit_margins(C, t: Templates, att: AttitudeSide, cascade, tilt_filter: float = 0.0) -> dict:
    """Per position candidate (C (n, F) on the cascade grid ``t``): {"cascade": (n,) dB, "noise_command":
    (n, F) dB, "crossover": (n,) rad/s, "path": (n, F)} for the specs turned on.

    cascade: 20 lg(attitude crossover / (ratio x position crossover)); noise_command: 20 lg(cap) -
    20 lg(max_k |u_p / n| / g x |u_att / r_att|).
    """
    out = {}
    if cascade.ratio > 0:
        wc = crossover(C, t, "max")
        with np.errstate(divide="ignore"):
            out["cascade"] = 20 * np.log10(att.crossover / (cascade.ratio * wc))
        out["crossover"] = wc
    if cascade.noise_command > 0:
        F = tilt_filter_response(tilt_filter, t.omega, t.T)
        path = noise_to_input(C, t).max(axis=-1) / cascade.gravity * (F * att.reference_gain)[None, :]
        with np.errstate(divide="ignore"):
            out["noise_command"] = 20 * np.log10(cascade.noise_command) - 20 * np.log10(path)
        out["path"] = path
    return out


@dataclass(frozen=True)
class LimitCheck:
    """One limit specification of a design: margins (dB, >= 0 met) at ``omega`` and what was measured."""

    name: str
    omega: np.ndarray
    margin_db: np.ndarray
    detail: dict

    @property
    def worst(self) -> tuple[float, float]:
        i = int(np.argmin(self.margin_db))
        return float(self.omega[i]), float(self.margin_db[i])


def design_of(lp, T: float):
    """The GPC design of a loop's parameters ``lp`` at period T."""
    g = lp.gpc
    return design_gpc(T, g.N, g.Nu, g.lam, g.alpha)


def limit_checks(spec, params, loop: str, intervals: dict) -> dict:
    """The limit specifications of ``spec`` (a TuningSpec) that are on, for ``loop`` of ``params`` (both
    loops: the cascade specs need the other one): {name: LimitCheck}.  ``intervals``: loop -> the admissible
    (omega_o_min, omega_o_max) of eq. (36)-(37), for the templates."""
    T = params.T
    out = {}
    tuning = spec.loop(loop)
    lp = getattr(params, loop)
    act = tuning.qft.actuator
    if act.u_max > 0:
        w = limit_frequencies(T, act.points)
        t = loop_templates(tuning, lp, intervals[loop], T, w)
        d = design_of(lp, T)
        C, Fp = C_response(d, w)[None], Fp_response(d, w)[None]
        ur = reference_to_input(C, Fp, t)[0].max(axis=-1) * act.reference.magnitude(w)
        out["actuator"] = LimitCheck("actuator", w, actuator_margins(C, Fp, t, act)[0],
                                     {"u_max": act.u_max, "peak_command": float(ur.max()),
                                      "at": float(w[int(np.argmax(ur))])})
    cas = spec.cascade
    if cas.ratio > 0 or cas.noise_command > 0:
        w = cascade_frequencies(T, cas.points)
        att = attitude_side(design_of(params.attitude, T),
                            loop_templates(spec.attitude, params.attitude, intervals["attitude"], T, w))
        tp = loop_templates(spec.position, params.position, intervals["position"], T, w)
        m = position_limit_margins(C_response(design_of(params.position, T), w)[None], tp, att, cas,
                                   params.position.tilt_filter)
        if "cascade" in m:
            wp = float(m["crossover"][0])
            out["cascade"] = LimitCheck("cascade", np.array([wp]), m["cascade"][:1],
                                        {"ratio": cas.ratio, "position_crossover": wp,
                                         "attitude_crossover": att.crossover,
                                         "achieved_ratio": att.crossover / wp if wp > 0 else float("inf")})
        if "noise_command" in m:
            path = m["path"][0]
            out["noise_command"] = LimitCheck("noise_command", w, m["noise_command"][0],
                                              {"cap": cas.noise_command, "peak_gain": float(path.max()),
                                               "at": float(w[int(np.argmax(path))])})
    return out
