"""Tuning specifications: uncertainty sets, ESO criterion, QFT specifications, search space (Section IV).

This is the one place where the paper's *tuning* numbers live (controller
numbers live in :mod:`companion.control.params`).  A tuning spec file is a
YAML mapping with ``position`` and/or ``attitude`` keys; every key omitted
keeps the default below::

    position:
      plant: {kf: [0.0096, 0.0144], m: [1.6, 2.4], b: [1.0, 1.0], grid: 5}
      eso: {m_p: 0.01, m_n: -20.0, omega_p: [0.01, 20.0], omega_n: [200.0, 1.0e5]}
      qft:
        frequencies: [0.01, 0.05, 0.1, 0.5, 1, 5, 10, 20]
        W_s: 1.17
        delta2: {num: [1, 0], den: [1, 2]}       # |jw / (jw + 2)|, eq. (40)
        input_gain: null                          # or [0.83, 1.25], or inertia (b = m_nom / m)
      search: {lam: [1.0e-8, 10.0], alpha: [0.0, 0.98], N: [100, 200, 400], Nu: [5, 10, 20, 40],
               objective: margin}

Position loop (paper, Section IV): G(s) = b / (s^2 + a s), a = kf / m, with
kf in [0.0096, 0.0144] and m in [1.6, 2.4] (Table 1 values +-20 %), eq. (30).

Attitude loop (the paper only says "considering the coupling effects as the
input disturbances, ... [37.5, 66.7]"): the channel plant is
G(s) = b / (s^2 + a s) with a = kf / J (eq. (1) with the gyroscopic terms
counted as input disturbances), kf in [0.0096, 0.0144] and J +-20 % of
Table 1 for every channel: J_x = J_y in [1.0, 1.5] (roll, pitch) and
J_z in [2.0, 3.0] (yaw).  This set is the position set's +-20 % applied to
the inertias; it is the one that gives the paper's lower end 37.5, because
the lower end is set by the largest a = 0.0144 / 1.0 (constraint (36) at
w = 0.01 needs omega_o >= 3 a / (10^(0.01/20) - 1)); J +-10 % would give
33.4.  The upper end, 66.7, does not depend on the set (eq. (35) is almost
independent of a).

The paper gives no QFT specifications for the attitude loop.  The defaults
here: the same robust stability W_s = 1.17, checked up to pi/T on the exact
sampled loop (``model: sampled``: at 100+ rad/s the ZOH and the discrete ESO
matter); the output and input disturbance bounds of the position loop
time-scaled by k = 5 (the usual rule that an inner loop be at least five
times faster than the outer one): delta_2,att(w) = delta_2,pos(w / k) and
k^-2 delta_3,pos(w / k) for the double integrator; no tracking check (the
paper designs F_p for the position loop only, Section IV-C-4).  With these
templates the disturbance bounds are feasible up to k of about 6 (at k = 7,
delta_2 fails at 140 rad/s).  The paper's own attitude loop is about 33
times faster than its position loop and violates W_s (nominal |T| peak 1.6
on the sampled loop); no design at its speed meets W_s, so the attitude
search defaults to ``objective: speed`` (the fastest design that meets
every bound).

Limits the paper does not state (off unless a spec turns them on; :mod:`companion.tuning.cascade`):
``<loop>.qft.actuator`` (the command a reference asks for within the actuator's authority) and the
top-level ``cascade`` block (time-scale separation of the two loops, the position-noise ->
attitude-command path).  ``--spec realistic`` (``specs/realistic.yaml``) is the realistic airframe's.

Input gain.  The plant's gain b of eq. (30) is the plant set's ``b`` range (the paper: b = b0 = 1, so
the ESO's model is exact in gain and, with a = kf / m near 0, G_eq of eq. (31) is 1 / s^2 for every
plant: the templates are almost a point).  The vehicle (``sim_bridge/dynamics.py``) inverts eq. (2)
with the *nominal* m and J, so a vehicle of mass m realizes b = m_nom / m (b = J_nom / J per attitude
axis): b in [0.83, 1.25] for m, J +-20 %.  ``<loop>.qft.input_gain`` puts that into the QFT templates
only (eq. (38)-(47), and the limit specifications built on them): ``[min, max]`` grids b independently
of m or J; ``inertia`` derives it per plant, b = I_nom / I with I_nom the middle of each inertia range
(times the plant set's ``b``).  The ESO interval of eq. (36)-(37) stays the plant set's: it is the
ESO's accuracy at its own b0, and |G_p| -> b / b0 at high frequency puts 0.01 dB out of reach of any
omega_o once b is uncertain.  The default (null) keeps the paper's templates.

Every range is ``[min, max]`` (min == max fixes the value); the uncertainty
grid puts ``grid`` linearly spaced values in each range (the intervals of eq. (35)-(37)).
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import Literal

from companion.config import load_yaml, shipped_file
from companion.control.schema import ConfigError, build, field

__all__ = [
    "TransferSpec", "PositionPlantSet", "AttitudePlantSet", "ESOCriterion", "QFTSpec", "SearchSpec",
    "PositionTuning", "AttitudeTuning", "TuningSpec", "InnerChannel", "LOOPS", "NOISE_MODELS", "PLANT_MODELS",
    "TEMPLATE_OMEGA_O", "OBJECTIVES", "load_spec", "check_range", "plant_samples", "ActuatorSpec", "CascadeSpec",
    "input_gain_range",
]

LOOPS = ("position", "attitude")
NOISE_MODELS = ("eq35", "eso-structure")
PLANT_MODELS = ("continuous", "sampled")
TEMPLATE_OMEGA_O = ("interval", "design")
OBJECTIVES = ("margin", "speed", "noise", "disturbance")
OMEGA_O_SPACINGS = ("linear", "log")


def check_range(key: str, rng, *, positive: bool = False, nonneg: bool = False) -> None:
    """A ``[min, max]`` pair: finite, ordered, and positive (or non-negative) when asked."""
    lo, hi = rng
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ConfigError("", key, f"range {list(rng)} is not finite")
    if lo > hi:
        raise ConfigError("", key, f"range {list(rng)} is inverted: min {lo} > max {hi}; give [min, max]")
    if positive and lo <= 0:
        raise ConfigError("", key, f"range {list(rng)} must be positive (min > 0)")
    if nonneg and lo < 0:
        raise ConfigError("", key, f"range {list(rng)} must be non-negative")


def _check_frequencies(key: str, values, allow_empty: bool = False) -> None:
    if not values and not allow_empty:
        raise ConfigError("", key, "empty list; give at least one frequency (rad/s)")
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise ConfigError("", key, f"frequency {v!r} is not positive; allowed (0, inf) rad/s")


@dataclass(frozen=True)
class TransferSpec:
    """A specification magnitude |num(jw) / den(jw)| (coefficients in descending powers of s)."""

    num: tuple[float, ...] = (1.0,)
    den: tuple[float, ...] = (1.0,)

    def __post_init__(self):
        if not self.num or not any(self.num):
            raise ConfigError("", "num", "empty or zero numerator")
        if not self.den or not any(self.den):
            raise ConfigError("", "den", "empty or zero denominator")

    def magnitude(self, w):
        import numpy as np
        s = 1j * np.asarray(w, float)
        return np.abs(np.polyval(self.num, s) / np.polyval(self.den, s))


def _plant_post_init(obj, inertia_key: str, inertias) -> None:
    check_range("kf", obj.kf, nonneg=True)
    check_range("b", obj.b, positive=True)
    for i, rng in enumerate(inertias):
        check_range(f"{inertia_key}[{i}]" if inertia_key == "J" else inertia_key, rng, positive=True)


@dataclass(frozen=True)
class InnerChannel:
    """How a position channel's command reaches its acceleration: H(s) = num / den, then a delay, with gain b.

    The horizontal channels go through the attitude loop (tilt set-point -> tilt), the vertical one through
    the rotors (thrust set-point -> thrust).  ``num``/``den`` in descending powers of s, H(0) = 1;
    ``delay`` (s) enters as a first-order Pade factor; ``b`` is the channel's input-gain range.
    """

    name: str = field("tilt")
    num: tuple[float, ...] = (1.0,)
    den: tuple[float, ...] = (1.0,)
    delay: tuple[float, float] = field((0.0, 0.0), doc="range of the pure delay, s")
    b: tuple[float, float] = field((1.0, 1.0), doc="range of the channel's input gain")

    def __post_init__(self):
        check_range("delay", self.delay, nonneg=True)
        check_range("b", self.b, positive=True)
        if not any(self.den) or not any(self.num):
            raise ConfigError("", "den", "empty transfer function")

    def variants(self, grid: int):
        """[(b, (num, den))] over the b range and the two ends of the delay range (Pade (1, 1))."""
        import numpy as np
        out = []
        delays = sorted({self.delay[0], self.delay[1]})
        for d in delays:
            num, den = np.asarray(self.num, float), np.asarray(self.den, float)
            if d > 0:
                num = np.polymul(num, [-d / 2, 1.0])
                den = np.polymul(den, [d / 2, 1.0])
            for b in _linspace(self.b, grid):
                out.append((float(b), (num, den)))
        return out


@dataclass(frozen=True)
class PositionPlantSet:
    """G(s) = b / (s^2 + (kf / m) s), eq. (30), over the gridded ranges; with ``inner_loop`` channels, times each
    channel's H(s) (the union over the channels: one position design for x, y and z)."""

    kf: tuple[float, float] = (0.0096, 0.0144)
    m: tuple[float, float] = (1.6, 2.4)
    b: tuple[float, float] = field((1.0, 1.0), doc="true input gain b (the ESO assumes b0); the paper: b = b0 = 1")
    grid: int = field(5, ge=2, le=41, doc="values per range (linear)")
    inner_loop: tuple[InnerChannel, ...] = field((), doc="the inner loop's channels (tune auto --inner-loop); "
                                                 "empty: an ideal inner loop, the paper's")

    def __post_init__(self):
        _plant_post_init(self, "m", (self.m,))

    @property
    def inertia_ranges(self) -> tuple[tuple[float, float], ...]:
        return (self.m,)

    nominal_inertia = 2.0   # Table 1: m
    nominal_kf = 0.012      # Table 1: k_f

    @property
    def nominal_a(self) -> float:
        """The nominal plant's a = k_f / inertia (eq. (30)): the plant of the nominal step and templates (an
        airframe's plant set, with inner-loop channels: the middle of its ranges)."""
        if self.inner_loop:
            return 0.5 * (self.kf[0] + self.kf[1]) / (0.5 * (self.m[0] + self.m[1]))
        return self.nominal_kf / self.nominal_inertia


@dataclass(frozen=True)
class AttitudePlantSet:
    """G(s) = b / (s^2 + (kf / J) s) for each channel's J range (roll/pitch, yaw)."""

    kf: tuple[float, float] = (0.0096, 0.0144)
    J: tuple[tuple[float, float], ...] = ((1.0, 1.5), (2.0, 3.0))
    b: tuple[float, float] = field((1.0, 1.0), doc="true input gain b (the ESO assumes b0)")
    grid: int = field(5, ge=2, le=41, doc="values per range (linear)")

    def __post_init__(self):
        if not self.J:
            raise ConfigError("", "J", "empty list of inertia ranges; give e.g. [[1.0, 1.5], [2.0, 3.0]]")
        _plant_post_init(self, "J", self.J)

    @property
    def inertia_ranges(self) -> tuple[tuple[float, float], ...]:
        return tuple(self.J)

    nominal_inertia = 1.25  # Table 1: J_x = J_y (roll and pitch are the binding channels)
    nominal_kf = 0.012      # Table 1: k_f

    @property
    def nominal_a(self) -> float:
        """The nominal plant's a = k_f / inertia (eq. (30)): the plant of the nominal step and templates."""
        return self.nominal_kf / self.nominal_inertia


@dataclass(frozen=True)
class ESOCriterion:
    """Eq. (36)-(37): |20 lg|Gp|| <= m_p on omega_p and 20 lg|Gn| <= m_n on omega_n."""

    m_p: float = field(0.01, gt=0, doc="dB, eq. (36)")
    m_n: float = field(-20.0, doc="dB, eq. (37)")
    omega_p: tuple[float, float] = (0.01, 20.0)
    omega_n: tuple[float, float] = field((200.0, 1.0e5), doc="[200, inf) in the paper; Gn is strictly proper")
    noise_model: str = field("eq35", choices=NOISE_MODELS,
                             doc="eq35: Gn as printed; eso-structure: noise -> output path of the ESO of eq. (9)")
    points: int = field(60, ge=2, le=2000, doc="log-spaced frequency samples per set")
    search: tuple[float, float] = field((1.0, 1.0e4), doc="omega_o range scanned, rad/s")

    def __post_init__(self):
        check_range("omega_p", self.omega_p, positive=True)
        check_range("omega_n", self.omega_n, positive=True)
        check_range("search", self.search, positive=True)


_PAPER_FREQUENCIES = (0.01, 0.05, 0.1, 0.5, 1.0, 5.0, 10.0, 20.0)


@dataclass(frozen=True)
class ActuatorSpec:
    """Actuator limit: the command a reference may ask for, max_k |R(jw) u / r (jw)| <= u_max, per frequency.

    u / r is the exact sampled loop's reference -> plant input path (the ESO's compensation included) for every
    template plant; R(s) is the largest reference amplitude the loop is given at each frequency (for the attitude
    loop of a position-controlled vehicle: the tilt limit, rolled off above the position loop's bandwidth).
    ``u_max`` 0 turns the check off (the paper states no actuator limit).
    """

    u_max: float = field(0.0, ge=0, doc="largest plant input the actuators realize (rad/s^2 or m/s^2); 0: off")
    reference: TransferSpec = field(default_factory=lambda: TransferSpec((1.0,), (1.0,)),
                                    doc="reference amplitude spectrum |R(jw)| (rad or m)")
    points: int = field(40, ge=2, le=2000, doc="log-spaced frequencies from 0.1 rad/s to pi/T")


@dataclass(frozen=True)
class CascadeSpec:
    """Specifications of the two loops together (:mod:`companion.tuning.cascade`).

    * ``ratio``: time-scale separation, the attitude loop's gain crossover at least ``ratio`` times the position
      loop's (worst cases over the two templates); 0: off.
    * ``noise_command``: the position-measurement noise -> attitude command path, position loop (noise -> u_p),
      the small-angle inversion (1 / g) and the attitude loop's reference -> input path, capped per frequency
      over the noise band up to pi/T, in (rad/s^2) per m; 0: off.

    ``tune auto`` designs the inner loop first: both are constraints when the position loop is tuned (the
    attitude loop given), and both are checked by ``tune qft`` for either loop.
    """

    ratio: float = field(0.0, ge=0, doc="attitude crossover / position crossover at least this; 0: off")
    noise_command: float = field(0.0, ge=0, doc="cap on |u_att / n_pos| per frequency, (rad/s^2)/m; 0: off")
    gravity: float = field(9.81, gt=0, doc="m/s^2, the small-angle inversion phi_d = u_p / g")
    points: int = field(60, ge=2, le=2000, doc="log-spaced frequencies from 0.05 rad/s to pi/T")


@dataclass(frozen=True)
class QFTSpec:
    """Eq. (38)-(47): frequencies, the three bounds' specifications, tracking bounds, models."""

    frequencies: tuple[float, ...] = _PAPER_FREQUENCIES
    stability_frequencies: tuple[float, ...] = field(
        (2.0, 3.5, 7.0, 50.0, 100.0, 200.0),
        doc="extra frequencies checked for robust stability only: near the resonance between the paper's points, "
            "and high frequencies (L must stay off the stability bound there, Section IV-C-3)")
    phase_step: float = field(5.0, gt=0, le=90, doc="controller phase grid step, deg, over [-360, 0]")
    W_s: float = field(1.17, gt=1, doc="robust stability |L / (1 + L)| <= W_s, eq. (38); > 1 (|T| -> 1 at low w)")
    delta2: TransferSpec = field(default_factory=lambda: TransferSpec((1.0, 0.0), (1.0, 2.0)))
    delta3: TransferSpec = field(default_factory=lambda: TransferSpec((1.0, 0.0), (1.0, 0.1)))
    tracking_lower: TransferSpec = field(default_factory=lambda: TransferSpec((0.98,), (0.1, 1.0, 1.0)))
    tracking_upper: TransferSpec = field(default_factory=lambda: TransferSpec((1.0, 1.02), (0.2, 0.85, 1.0)))
    tracking: bool = field(True, doc="check the tracking bounds of eq. (44)-(47)")
    model: str = field("continuous", choices=PLANT_MODELS,
                       doc="continuous: G_eq(jw) of eq. (31); sampled: the exact discrete loop (ZOH plant, "
                           "discrete ESO) at z = exp(jwT)")
    template_omega_o: str = field("interval", choices=TEMPLATE_OMEGA_O,
                                  doc="interval: omega_o gridded over the admissible interval (the paper's set); "
                                      "design: omega_o fixed at the loop's value")
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec, doc="actuator limit (off unless u_max > 0)")
    input_gain: tuple[float, float] | Literal["inertia"] | None = field(
        None, doc="the plant gain b the templates sweep: null: the plant set's b (the paper's b = b0); "
                  "[min, max]: gridded independently of m or J; inertia: b = I_nom / I per plant (the "
                  "vehicle's nominal allocation), I_nom the middle of each inertia range")

    def __post_init__(self):
        _check_frequencies("frequencies", self.frequencies)
        _check_frequencies("stability_frequencies", self.stability_frequencies, allow_empty=True)
        if isinstance(self.input_gain, tuple):
            check_range("input_gain", self.input_gain, positive=True)


@dataclass(frozen=True)
class SearchSpec:
    """The space ``tune auto`` searches (coarse grid, then local refinement)."""

    lam: tuple[float, float] = field((1.0e-8, 10.0), doc="lambda range, searched in log10")
    alpha: tuple[float, float] = (0.0, 0.98)
    N: tuple[int, ...] = (100, 200, 400)
    Nu: tuple[int, ...] = (5, 10, 20, 40)
    omega_o: int = field(5, ge=1, le=50, doc="omega_o values tried in the interval (template_omega_o: design)")
    omega_o_spacing: str = field("linear", choices=OMEGA_O_SPACINGS,
                                 doc="how the omega_o values divide the interval: linear, or log (equal ratios: an "
                                     "interval of 1 to 67 rad/s gridded linearly has nothing between 1 and 14)")
    lam_points: int = field(25, ge=2, le=400)
    alpha_points: int = field(50, ge=2, le=400)
    refine: int = field(3, ge=0, le=10, doc="local refinement rounds")
    resolution_db: float = field(0.01, gt=0, doc="margins closer than this are ties (lexicographic max-min)")
    iae_digits: int = field(9, ge=3, le=15, doc="objective speed: step IAEs equal to this many decimals are ties "
                                                "(then the margins rank them); fewer where the IAE is flat across "
                                                "candidates, so that the last bits of a machine's BLAS do not pick")
    noise_gain: float = field(0.0, ge=0, doc="cap on the noise gain max |C / (1 + L)| over the template and the "
                                             "noise band of eq. (37) up to pi/T; 0: the base parameters' value")
    step_iae: float = field(0.0, ge=0, doc="cap on the predicted IAE (eq. (49)) of the nominal unit step of Phi, "
                                           "eq. (45), exact sampled loop; 0: the base parameters' value (objective "
                                           "speed: no cap)")
    horizon: float = field(10.0, gt=0, le=600, doc="step-response horizon for step_iae, s")
    objective: str = field("margin", choices=OBJECTIVES,
                           doc="margin: the largest worst-case margin (lexicographic max-min) with the noise gain "
                               "and step IAE capped; speed: the smallest step IAE with every margin >= min_margin_db "
                               "and the noise gain capped; noise: the smallest noise gain with every margin >= "
                               "min_margin_db and the step IAE capped; disturbance: the fastest observer (largest "
                               "omega_o) with every margin >= min_margin_db and both capped, ties by step IAE")
    min_margin_db: float = field(0.0, ge=0, doc="objectives speed, noise and disturbance: the margin every bound "
                                                "must keep, dB")

    def __post_init__(self):
        check_range("lam", self.lam, positive=True)
        check_range("alpha", self.alpha, nonneg=True)
        if self.alpha[1] >= 1:
            raise ConfigError("", "alpha", f"range {list(self.alpha)} must stay below 1 (eq. (24): 0 <= alpha < 1)")
        for key, vals in (("N", self.N), ("Nu", self.Nu)):
            if not vals:
                raise ConfigError("", key, "empty list; give at least one horizon")
            if any(v < 1 for v in vals):
                raise ConfigError("", key, f"horizons {list(vals)} must be >= 1")
        if min(self.Nu) > max(self.N):
            raise ConfigError("", "Nu", f"no pair with Nu <= N: Nu {list(self.Nu)}, N {list(self.N)}")


def _time_scaled(k: float) -> QFTSpec:
    """The position specifications time-scaled by k (see the module docstring), for the attitude loop."""
    return QFTSpec(
        frequencies=tuple(k * w for w in _PAPER_FREQUENCIES),
        stability_frequencies=(2.0 * k, 3.5 * k, 7.0 * k, 150.0, 200.0, 300.0, 450.0, 600.0),
        W_s=1.17,
        delta2=TransferSpec((1.0, 0.0), (1.0, 2.0 * k)),
        delta3=TransferSpec((1.0 / k ** 2, 0.0), (1.0, 0.1 * k)),
        tracking_lower=TransferSpec((0.98,), (0.1 / k ** 2, 1.0 / k, 1.0)),
        tracking_upper=TransferSpec((1.0 / k, 1.02), (0.2 / k ** 2, 0.85 / k, 1.0)),
        tracking=False,
        model="sampled",
    )


ATTITUDE_TIME_SCALE = 5.0


@dataclass(frozen=True)
class PositionTuning:
    plant: PositionPlantSet = field(default_factory=PositionPlantSet)
    eso: ESOCriterion = field(default_factory=ESOCriterion)
    qft: QFTSpec = field(default_factory=QFTSpec)
    search: SearchSpec = field(default_factory=SearchSpec)


@dataclass(frozen=True)
class AttitudeTuning:
    plant: AttitudePlantSet = field(default_factory=AttitudePlantSet)
    eso: ESOCriterion = field(default_factory=ESOCriterion)
    qft: QFTSpec = field(default_factory=lambda: _time_scaled(ATTITUDE_TIME_SCALE))
    search: SearchSpec = field(default_factory=lambda: SearchSpec(lam=(1.0e-11, 1.0e-3), N=(200, 500, 1000),
                                                                  Nu=(10, 50, 200), objective="speed"))


@dataclass(frozen=True)
class TuningSpec:
    position: PositionTuning = field(default_factory=PositionTuning)
    attitude: AttitudeTuning = field(default_factory=AttitudeTuning)
    cascade: CascadeSpec = field(default_factory=CascadeSpec)

    def loop(self, name: str):
        if name not in LOOPS:
            raise ValueError(f"unknown loop {name!r}; allowed: {', '.join(LOOPS)}")
        return getattr(self, name)


def _linspace(rng, n: int):
    import numpy as np
    lo, hi = rng
    return np.array([lo]) if lo == hi else np.linspace(lo, hi, n)


def plant_samples(plant_set, input_gain=None, channels: bool = True) -> dict:
    """The gridded plants of a plant set: arrays ``kf``, ``inertia`` (m or J), ``b`` and ``a = kf / inertia``.

    Each range contributes ``grid`` linearly spaced values (one when min == max); the attitude set is
    the union over its channels' J ranges (duplicates removed).  ``input_gain`` (a QFTSpec's, see the
    module docstring): None keeps the set's ``b`` range, ``(min, max)`` replaces it, ``"inertia"``
    multiplies it by I_nom / I, I_nom the middle of the plant's inertia range.  With inner-loop channels
    (``channels``, the templates' plants) each channel's plants carry its own b range, its H(s) (``inner``) and
    its name (``channel``);
    without (the ESO interval of eq. (36)-(37), the ESO's accuracy at its own b0) the plant set's b.
    """
    import numpy as np
    kf = _linspace(plant_set.kf, plant_set.grid)
    channels = getattr(plant_set, "inner_loop", ()) if channels else ()
    if channels:
        # Each channel's plants: kf x m x its own b range x its delays (the channel's H(s) per plant, "inner").
        rows, inner, names = [], [], []
        for ch in channels:
            for m in _linspace(plant_set.m, plant_set.grid):
                for k in kf:
                    for b, tf in ch.variants(3):
                        rows.append((k, m, b))
                        inner.append(tf)
                        names.append(ch.name)
        table = np.asarray(rows, float)
        return {"kf": table[:, 0], "inertia": table[:, 1], "b": table[:, 2], "a": table[:, 0] / table[:, 1],
                "inner": inner, "channel": np.array(names)}
    b = _linspace(input_gain if isinstance(input_gain, tuple) else plant_set.b, plant_set.grid)
    rows = []
    for rng in plant_set.inertia_ranges:
        J = _linspace(rng, plant_set.grid)
        K, I, B = np.meshgrid(kf, J, b, indexing="ij")
        if input_gain == "inertia":
            B = B * (0.5 * (rng[0] + rng[1])) / I
        rows.append(np.column_stack([K.ravel(), I.ravel(), B.ravel()]))
    table = np.unique(np.concatenate(rows), axis=0)
    return {"kf": table[:, 0], "inertia": table[:, 1], "b": table[:, 2], "a": table[:, 0] / table[:, 1]}


def input_gain_range(plant_set, input_gain=None) -> tuple[float, float]:
    """(min, max) of the plant gain b the templates sweep (:func:`plant_samples`)."""
    b = plant_samples(plant_set, input_gain)["b"]
    return float(b.min()), float(b.max())


SPEC_DIR = pathlib.Path(__file__).resolve().parent / "specs"


def load_spec(path: str | pathlib.Path | None = None, _seen: tuple = ()) -> TuningSpec:
    """The paper's specifications, or a spec file's: a path or the name of a shipped one (``realistic``)
    (validated; one-line :class:`ConfigError` on bad input).  A file's ``base: NAME`` (a shipped spec or a path)
    is the spec its keys override, merged key by key (``x500-wind`` is ``x500`` with another search)."""
    if path is None:
        return TuningSpec()
    path = shipped_file(str(path), SPEC_DIR, "tuning spec")
    data = load_yaml(path)
    base = None
    if isinstance(data, dict) and "base" in data:
        data = dict(data)
        name = data.pop("base")
        if not isinstance(name, str) or not name:
            raise ConfigError(str(path), "base", f"value {name!r} must be a spec's name or path")
        here = path.resolve()
        if here in _seen:
            raise ConfigError(str(path), "base", "the specs' bases form a cycle")
        base = load_spec(name, _seen + (here,))
    return build(TuningSpec, data, str(path), base=base)
