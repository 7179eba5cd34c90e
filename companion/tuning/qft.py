"""QFT templates, bounds and loop checks for ADRC-GPC, eq. (38)-(47) (Section IV-C).

Templates.  The plants of the loop's uncertainty set (gridded, see
:mod:`companion.tuning.spec`), times the ESO bandwidths of the template set
(``template_omega_o: interval``: ``grid`` values over the admissible
interval, the paper's {G_eq | kf, m, omega_o}; ``design``: the loop's own
omega_o), evaluated at each design frequency with G_eq of eq. (31)
(``model: continuous``) or the exact sampled loop (``model: sampled``).  The plant gain b of
eq. (30) is the plant set's unless ``qft.input_gain`` sweeps it (b = m_nom / m or J_nom / J, the
vehicle's; :mod:`companion.tuning.spec`).  :func:`template_spread` measures a template's extent
per frequency.  With b = b0 and a = kf / m near 0 G_eq = 1 / s^2 for every omega_o, eq. (31), so the
paper's templates are almost a point; an uncertain b spreads the u0 -> y template to 20 lg(b_max /
b_min) above omega_o (below it the ESO compensates the gain error) and the z1 template around omega_o
only (the ESO's estimate follows its own model b0 / s^2 far above it).

Which output the GPC feeds back follows the loop's ``gpc.feedback``: y as in
eq. (28) (``measurement``, as the paper's experiments read it; then the loop
plant is G_eq), or the ESO's estimate z1 (``estimate``, the parameters'
default; then the loop plant is u0 -> z1,
:func:`companion.tuning.models.Geq_estimate`).  ``Templates.P`` is the loop
plant, ``Templates.Py`` the u0 -> y path used by the input bound and the
tracking check; the two coincide for eq. (28).

Bounds, eq. (42).  With G_eq(jw_i) = p e^{j beta} and C(jw_i) = q e^{j gamma},
each specification is a quadratic A q^2 + B q + Cc >= 0 in the controller
magnitude q at a fixed phase gamma (phi = beta + gamma):

    (38) robust stability  |L / (1 + L)| <= W_s :  p^2 (1 - 1/W_s^2) q^2 + 2 p cos(phi) q + 1 >= 0
    (40) output disturbance |1 / (1 + L)| <= d2  :  p^2 q^2 + 2 p cos(phi) q + 1 - 1/d2^2 >= 0
    (41) input disturbance  |G / (1 + L)| <= d3  :  p^2 q^2 + 2 p cos(phi) q + 1 - p_y^2/d3^2 >= 0

(the "lg" printed in eq. (38) is not meant: W_s = 1.17 is the linear peak
that gives the 5.4 dB / 50 deg margins of eq. (39)).  A > 0 in all three
(W_s > 1 is enforced), so each plant forbids one open interval of q between
the real roots; the bound at (w, gamma) is the union of these intervals over
the template, merged here into disjoint components.  The phase grid is
[-360, 0] deg in ``phase_step`` steps.

Loop check.  For the nominal loop L0(jw) = C G_eq,0 each (frequency,
specification) gets a signed margin in dB: the worst-case slack of the
closed-loop inequality over the whole template,
20 lg delta - max_k 20 lg |S(P_k C)|.  It is >= 0 exactly when L0 lies on the
allowed side of the bound at that frequency (tested against the bounds);
:attr:`QFTCheck.gain_margins` also gives the distance in dB from |L0| to the
bound along the magnitude axis at the controller's phase (inf: no bound at
that phase).  Tracking, eq. (44)-(47): every template plant's
|Phi| = |F_p P C / (1 + P C)| must lie in [delta_4lo, delta_4up]; its
margin is the smaller dB distance to the two limits.  The sampled closed loop
(:func:`companion.tuning.models.closed_loop_poles`) is also checked for
stability for every template plant, since meeting bounds at a few
frequencies does not by itself prove stability.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.control.gpc import GPCDesign

from .models import C_response, Fp_response, Geq, Geq_estimate, closed_loop_poles, sampled_response
from .spec import QFTSpec, plant_samples

__all__ = [
    "SPECS", "SPEC_EQUATION", "SPEC_KEY", "Templates", "make_templates", "phase_grid", "quadratic",
    "forbidden_intervals", "merge_intervals", "Bounds", "bounds_at", "compute_bounds",
    "closed_loop_margins", "tracking_margins", "signed_distance_db", "QFTCheck", "check_design",
    "noise_frequencies", "noise_gain", "noise_to_input", "spec_path", "template_spread",
]

SPECS = ("stability", "output", "input")
SPEC_EQUATION = {"stability": "(38)", "output": "(40)", "input": "(41)", "tracking": "(44)",
                 "actuator": "(actuator limit)", "cascade": "(cascade)", "noise_command": "(noise to command)"}
SPEC_KEY = {"stability": "W_s", "output": "delta2", "input": "delta3", "tracking": "tracking_lower/tracking_upper",
            "actuator": "actuator.u_max", "cascade": "cascade.ratio", "noise_command": "cascade.noise_command"}


def spec_path(loop: str, spec: str) -> str:
    """Where a specification lives in a tuning spec file: the loop's ``qft`` block, or the top-level
    ``cascade`` block (the two loops together)."""
    return SPEC_KEY[spec] if spec in ("cascade", "noise_command") else f"{loop}.qft.{SPEC_KEY[spec]}"


@dataclass(frozen=True)
class Templates:
    """Plant responses at the frequencies ``omega`` (F,) for K plants.

    ``P`` (F, K): u0 -> the signal the GPC feeds back (y for eq. (28), or the ESO estimate z1): the loop
    is L = C P.  ``Py`` (F, K): u0 -> y, for the input-disturbance bound and tracking.  ``nominal`` and
    ``nominal_y`` (F,): the same for the nominal plant.  With ``noise=True`` also the sampled noise paths
    ``Gu`` (u0 -> u), ``Nu`` (n -> u), ``Nf`` (n -> fed-back signal) and the sampled loop plant ``Ps``,
    GPC loop open.
    """

    omega: np.ndarray
    P: np.ndarray
    nominal: np.ndarray
    samples: dict            # (K,) arrays: kf, inertia, b, a, omega_o
    model: str
    T: float
    Py: np.ndarray = None
    nominal_y: np.ndarray = None
    feedback: str = "measurement"
    Gu: np.ndarray = None
    Nu: np.ndarray = None
    Nf: np.ndarray = None
    Ps: np.ndarray = None     # the sampled loop plant (= P when model is sampled)

    @property
    def plants(self) -> int:
        return self.P.shape[1]

    def at(self, omega: float) -> np.ndarray:
        i = int(np.argmin(np.abs(self.omega - omega)))
        return self.P[i]


def _responses(model, w, wo, a, b, b0, T, discretization, feedback, noise=False, inner=None):
    """(P_feedback, P_y[, Gu, Nu, Nf]) arrays (F, K); ``inner``: per plant the inner loop's (num, den)."""
    if model not in ("continuous", "sampled"):
        raise ValueError(f"unknown plant model {model!r}")
    if feedback not in ("measurement", "estimate"):
        raise ValueError(f"unknown feedback {feedback!r}; allowed: measurement, estimate")
    if inner is not None and model != "sampled":
        raise ValueError("an inner-loop model needs qft.model: sampled")
    H = sampled_response(w, wo, a, b, b0, T, discretization, inner) if (model == "sampled" or noise) else None
    if model == "continuous":
        Py = Geq(w, wo, a, b, b0)
        Pf = Py if feedback == "measurement" else Geq_estimate(w, wo, a, b, b0)
    else:
        Py = H[..., 0, 0]
        Pf = Py if feedback == "measurement" else H[..., 1, 0]
    if not noise:
        return Pf, Py
    Nf = H[..., 0, 1] + 1.0 if feedback == "measurement" else H[..., 1, 1]
    Ps = H[..., 0, 0] if feedback == "measurement" else H[..., 1, 0]
    return Pf, Py, H[..., 2, 0], H[..., 2, 1], Nf, Ps


def make_templates(tuning, omega_o: float, interval: tuple[float, float] | None, T: float, omega=None,
                   b0: float = 1.0, discretization: str = "zoh-current", nominal: dict | None = None,
                   feedback: str = "measurement", noise: bool = False) -> Templates:
    """Templates of a loop's tuning spec for a design ESO bandwidth ``omega_o``.

    ``interval`` is the admissible (omega_o_min, omega_o_max) (used when ``template_omega_o: interval``).
    ``nominal`` overrides the nominal plant (default: Table 1 kf, m or J_x, and b = b0).  ``feedback`` is
    the loop's ``gpc.feedback``; ``noise`` adds the sampled noise paths (for :func:`noise_gain`).
    """
    qft: QFTSpec = tuning.qft
    if omega is None:
        omega = np.array(sorted(set(qft.frequencies) | set(qft.stability_frequencies)), float)
    omega = np.atleast_1d(np.asarray(omega, float))
    smp = plant_samples(tuning.plant, qft.input_gain)
    if qft.template_omega_o == "interval":
        if interval is None:
            raise ValueError("template_omega_o 'interval' needs the admissible omega_o interval")
        lo, hi = interval
        wos = np.array([lo]) if lo == hi else np.linspace(lo, hi, tuning.plant.grid)
    else:
        wos = np.array([float(omega_o)])
    K0 = smp["a"].size
    inner0 = smp.pop("inner", None)
    samples = {k: np.tile(v, wos.size) for k, v in smp.items()}
    samples["omega_o"] = np.repeat(wos, K0)
    if inner0 is not None:
        samples["inner"] = list(inner0) * wos.size
    out = _responses(qft.model, omega, samples["omega_o"], samples["a"], samples["b"], b0, T, discretization,
                     feedback, noise, samples.get("inner"))
    nom = nominal or {}
    a0 = nom.get("a", tuning.plant.nominal_a)
    bn = nom.get("b", b0)
    P0, P0y = _responses(qft.model, omega, np.array([float(omega_o)]), np.array([a0]), np.array([bn]), b0, T,
                         discretization, feedback, inner=None if inner0 is None else [inner0[0]])
    extra = dict(zip(("Gu", "Nu", "Nf", "Ps"), out[2:])) if noise else {}
    return Templates(omega=omega, P=out[0], nominal=P0[:, 0], samples=samples, model=qft.model, T=T, Py=out[1],
                     nominal_y=P0y[:, 0], feedback=feedback, **extra)


def template_spread(P, nominal) -> tuple[np.ndarray, np.ndarray]:
    """Extent of templates P (F, K) around their nominal points (F,): (dB, deg) arrays (F,),
    max - min over the template of 20 lg|P| and of arg(P / P0) (in (-180, 180], no wrap for a template
    narrower than a half turn)."""
    P = np.asarray(P, complex)
    rel = P / np.asarray(nominal, complex)[:, None]
    mag = 20 * np.log10(np.abs(rel))
    ph = np.degrees(np.angle(rel))
    return mag.max(axis=1) - mag.min(axis=1), ph.max(axis=1) - ph.min(axis=1)


def phase_grid(step: float = 5.0) -> np.ndarray:
    """Controller phases gamma in [-360, 0] deg (inclusive) every ``step`` deg."""
    n = int(round(360.0 / step))
    return np.linspace(-360.0, 0.0, n + 1)


def quadratic(spec: str, p, phi, W_s: float, delta, p_num=None):
    """Coefficients (A, B, Cc) of eq. (42) for magnitudes p, angles phi = beta + gamma (rad), limit delta.

    ``p_num``: |u0 -> y| in the input-disturbance numerator when the loop feeds back z1 (default p).
    """
    p = np.asarray(p, float)
    pn = p if p_num is None else np.asarray(p_num, float)
    Bq = 2.0 * p * np.cos(phi)
    if spec == "stability":
        return p * p * (1.0 - 1.0 / (W_s * W_s)), Bq, np.ones_like(Bq)
    if spec == "output":
        return p * p, Bq, np.full_like(Bq, 1.0) - 1.0 / (np.asarray(delta, float) ** 2)
    if spec == "input":
        return p * p, Bq, 1.0 - pn * pn / (np.asarray(delta, float) ** 2)
    raise ValueError(f"unknown specification {spec!r}; allowed: {', '.join(SPECS)}")


def forbidden_intervals(spec: str, p, phi, W_s: float, delta, p_num=None):
    """Per plant, the open interval (lo, hi) of controller magnitudes q > 0 that violates ``spec``.

    NaN where the plant forbids nothing.  lo is clipped at 0 (forbidden from q = 0 up to hi).
    """
    A, B, Cc = quadratic(spec, p, phi, W_s, delta, p_num)
    disc = B * B - 4.0 * A * Cc
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.where(disc > 0, disc, np.nan))
        r1 = (-B - sq) / (2.0 * A)
        r2 = (-B + sq) / (2.0 * A)
    valid = np.isfinite(r2) & (r2 > 0)
    lo = np.where(valid, np.maximum(r1, 0.0), np.nan)
    hi = np.where(valid, r2, np.nan)
    return lo, hi


def merge_intervals(lo, hi):
    """Union of the intervals along the last axis -> (starts, ends), NaN-padded, sorted by start."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    shape = lo.shape
    R = int(np.prod(shape[:-1])) if lo.ndim > 1 else 1
    K = shape[-1]
    lo2 = lo.reshape(R, K)
    hi2 = hi.reshape(R, K)
    empty = ~np.isfinite(lo2)
    los = np.where(empty, np.inf, lo2)
    his = np.where(empty, -np.inf, hi2)
    order = np.argsort(los, axis=1, kind="stable")
    los = np.take_along_axis(los, order, axis=1)
    his = np.take_along_axis(his, order, axis=1)
    cm = np.maximum.accumulate(his, axis=1)
    prev = np.concatenate([np.full((R, 1), -np.inf), cm[:, :-1]], axis=1)
    start = np.isfinite(los) & (los > prev)
    comp = np.cumsum(start, axis=1) - 1
    rows = np.repeat(np.arange(R), K)
    starts = np.full((R, K), np.nan)
    ends = np.full((R, K), -np.inf)
    valid = np.isfinite(los).ravel()
    cflat = comp.ravel()
    starts[rows[start.ravel()], cflat[start.ravel()]] = los.ravel()[start.ravel()]
    np.maximum.at(ends, (rows[valid], cflat[valid]), his.ravel()[valid])
    ends = np.where(np.isfinite(starts), ends, np.nan)
    return starts.reshape(shape), ends.reshape(shape)


def signed_distance_db(q, starts, ends):
    """Signed dB distance of magnitude q (...,) from the forbidden components (..., M): > 0 outside.

    Inside a component the distance is to its nearer edge (an edge at q = 0 cannot be reached);
    +inf when nothing is forbidden.
    """
    q = np.asarray(q, float)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        lq = 20 * np.log10(q)
        ls = np.where(starts > 0, 20 * np.log10(np.where(starts > 0, starts, 1.0)), -np.inf)
        le = 20 * np.log10(ends)
    has = np.isfinite(ends)
    inside = has & (q > np.where(has, starts, np.inf)) & (q < np.where(has, ends, -np.inf))
    d_in = np.minimum(lq - ls, le - lq)
    d_out = np.where(q <= np.where(has, starts, np.inf), ls - lq, lq - le)
    d_out = np.where(has, d_out, np.inf)
    any_in = inside.any(axis=-1)
    d_inside = -np.min(np.where(inside, d_in, np.inf), axis=-1)
    return np.where(any_in, d_inside, np.min(d_out, axis=-1))


def _delta(spec: str, qft: QFTSpec, w):
    w = np.asarray(w, float)
    if spec == "stability":
        return np.full(w.shape, qft.W_s)
    if spec == "output":
        return qft.delta2.magnitude(w)
    if spec == "input":
        return qft.delta3.magnitude(w)
    raise ValueError(spec)


@dataclass(frozen=True)
class Bounds:
    """Bounds at one frequency: per spec, merged forbidden components of q (n_phase, M) (NaN-padded).

    ``combined`` is the union over the three specs.  Nichols coordinates of the nominal loop:
    |L0| dB = 20 lg q + 20 lg |P0|, arg L0 = gamma + arg P0.
    """

    omega: float
    phases: np.ndarray          # controller phase gamma, deg
    nominal: complex
    components: dict            # spec -> (starts, ends)
    specs: tuple

    def nichols(self, spec: str = "combined"):
        """(L0 phase deg in [-360, 0), start dB, end dB) arrays for plotting; -inf dB where start == 0."""
        starts, ends = self.components[spec]
        ph = np.mod(self.phases + np.degrees(np.angle(self.nominal)) + 360.0, 360.0) - 360.0
        g0 = 20 * np.log10(abs(self.nominal))
        with np.errstate(divide="ignore", invalid="ignore"):
            return ph, 20 * np.log10(starts) + g0, 20 * np.log10(ends) + g0


def bounds_at(P, omega: float, qft: QFTSpec, phases=None, specs=SPECS, nominal: complex = 1.0,
              Py=None) -> Bounds:
    """The bounds of eq. (42) at one frequency for template points P (K,), over the phase grid.

    ``Py`` (K,): u0 -> y when it differs from the loop path P (z1 feedback), for the input bound.
    """
    P = np.asarray(P, complex)
    pn = None if Py is None else np.abs(np.asarray(Py, complex))[None, :]
    if phases is None:
        phases = phase_grid(qft.phase_step)
    phases = np.asarray(phases, float)
    p = np.abs(P)[None, :]
    phi = np.angle(P)[None, :] + np.radians(phases)[:, None]
    comps = {}
    all_lo, all_hi = [], []
    for spec in specs:
        lo, hi = forbidden_intervals(spec, p, phi, qft.W_s, _delta(spec, qft, omega), pn)
        comps[spec] = merge_intervals(lo, hi)
        all_lo.append(lo)
        all_hi.append(hi)
    comps["combined"] = merge_intervals(np.concatenate(all_lo, axis=1), np.concatenate(all_hi, axis=1))
    return Bounds(omega=float(omega), phases=phases, nominal=complex(nominal), components=comps, specs=tuple(specs))


def _specs_at(qft: QFTSpec, w: float) -> tuple:
    """Specifications checked at frequency w: all three at the design frequencies, stability at the extra ones."""
    if any(np.isclose(w, f) for f in qft.frequencies):
        return SPECS
    return ("stability",)


def compute_bounds(templates: Templates, qft: QFTSpec, phases=None) -> list[Bounds]:
    return [bounds_at(templates.P[i], w, qft, phases, _specs_at(qft, w), templates.nominal[i],
                      None if templates.Py is None else templates.Py[i])
            for i, w in enumerate(templates.omega)]


def closed_loop_margins(P, C, qft: QFTSpec, omega, Py=None, specs=SPECS) -> dict:
    """Worst-case slack (dB) of (38), (40), (41) over the template: P (F, K), C (..., F) -> {spec: (..., F)}, for
    the ``specs`` asked.  max 1 / |1 + L| is taken as 1 / min |1 + L| (the same bits: 1 / x rounds monotonically)."""
    C = np.asarray(C, complex)[..., None]
    L = C * P
    onepl = np.abs(1.0 + L)
    out = {}
    with np.errstate(divide="ignore"):
        if "stability" in specs:
            out["stability"] = 20 * np.log10(qft.W_s) - 20 * np.log10(np.max(np.abs(L) / onepl, axis=-1))
        if "output" in specs:
            out["output"] = 20 * np.log10(qft.delta2.magnitude(omega)) - 20 * np.log10(1.0 / np.min(onepl, axis=-1))
        if "input" in specs:
            aP = np.abs(P if Py is None else Py)
            out["input"] = 20 * np.log10(qft.delta3.magnitude(omega)) - 20 * np.log10(np.max(aP / onepl, axis=-1))
    return out


def tracking_margins(P, C, Fp, qft: QFTSpec, omega, Py=None):
    """Eq. (44)-(47): dB slack of every template |Phi| inside [delta_4lo, delta_4up] -> (..., F).

    Phi = F_p C P_y / (1 + C P) (P_y = P when the loop feeds back y)."""
    C = np.asarray(C, complex)[..., None]
    L = C * P
    num = L if Py is None else C * Py
    phi = np.abs(np.asarray(Fp, complex)[..., None] * num / (1.0 + L))
    lo = 20 * np.log10(qft.tracking_lower.magnitude(omega))
    up = 20 * np.log10(qft.tracking_upper.magnitude(omega))
    return np.minimum(20 * np.log10(np.min(phi, axis=-1)) - lo, up - 20 * np.log10(np.max(phi, axis=-1)))


def noise_frequencies(omega_n: tuple[float, float], T: float, n: int = 8) -> np.ndarray:
    """The noise band of eq. (37), [omega_n_min, omega_n_max], cut at the Nyquist frequency pi / T."""
    hi = min(omega_n[1], np.pi / T)
    lo = min(omega_n[0], hi)
    return np.array([hi]) if lo >= hi else np.geomspace(lo, hi, n)


def noise_to_input(C, t: Templates) -> np.ndarray:
    """|u / n| (..., F, K): measurement noise -> plant input of the closed GPC loop, sampled model,
    u / n = N_u - G_u C N_f / (1 + C P) (templates made with ``noise=True``); C (..., F)."""
    C = np.asarray(C, complex)[..., None]
    return np.abs(t.Nu - t.Gu * C * t.Nf / (1.0 + C * t.Ps))


def noise_gain(templates: Templates, C) -> np.ndarray:
    """Worst-case measurement noise -> plant input u gain over the template and its frequencies: (...,)."""
    return np.max(noise_to_input(C, templates), axis=(-2, -1))


@dataclass
class QFTCheck:
    """The check of a design against its bounds (see the module docstring)."""

    omega: np.ndarray
    margins: dict                 # spec -> (F,) dB, NaN where not checked; includes "tracking"
    gain_margins: dict            # spec -> (F,) dB distance of |L0| to the bound at its phase
    nominal_L: np.ndarray         # (F,) complex
    stable: bool
    max_pole: float               # largest |pole| of the sampled loop over the template plants
    plants: int
    model: str
    noise_gain: float = float("nan")    # max |u / n| over the noise band (see noise_gain)
    extra: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)    # name -> companion.tuning.cascade.LimitCheck
    spread_db: np.ndarray = None     # (F,) template extent of the loop plant P (template_spread)
    spread_deg: np.ndarray = None
    input_gain: tuple = (1.0, 1.0)   # (min, max) of the plant gain b over the template

    def _rows(self):
        for spec, v in self.margins.items():
            yield from ((spec, float(w), float(m)) for w, m in zip(self.omega, v) if np.isfinite(m))
        for name, lim in self.limits.items():
            yield from ((name, float(w), float(m)) for w, m in zip(lim.omega, lim.margin_db))

    @property
    def met(self) -> bool:
        return bool(self.stable and all(m >= 0 for _, _, m in self._rows()))

    def worst(self) -> tuple[str, float, float]:
        """(spec, frequency, margin) of the smallest margin (the limit specifications included)."""
        return min(self._rows(), key=lambda r: r[2], default=("", float("nan"), np.inf))

    def failures(self) -> list[tuple[str, float, float]]:
        return [r for r in self._rows() if r[2] < 0]


def check_design(design: GPCDesign, templates: Templates, qft: QFTSpec, b0: float = 1.0,
                 discretization: str = "zoh-current", stability: bool = True,
                 noise_templates: Templates | None = None) -> QFTCheck:
    """Margins of the nominal loop C G_eq,0 against every bound and the tracking check."""
    w = templates.omega
    C = C_response(design, w)
    Fp = Fp_response(design, w)
    cl = closed_loop_margins(templates.P, C, qft, w, templates.Py)
    tr = tracking_margins(templates.P, C, Fp, qft, w, templates.Py)
    mask_all = np.array([_specs_at(qft, x) == SPECS for x in w])
    margins = {s: np.where(mask_all | (s == "stability"), cl[s], np.nan) for s in SPECS}
    margins["tracking"] = np.where(mask_all & qft.tracking, tr, np.nan)
    # Distance along the magnitude axis to each bound, at the controller's exact phase.
    gm = {}
    gamma = np.degrees(np.angle(C))
    for s in SPECS:
        vals = np.full(w.shape, np.nan)
        for i in range(w.size):
            if s not in _specs_at(qft, w[i]):
                continue
            b = bounds_at(templates.P[i], w[i], qft, phases=[gamma[i]], specs=(s,),
                          Py=None if templates.Py is None else templates.Py[i])
            st, en = b.components[s]
            vals[i] = float(signed_distance_db(abs(C[i]), st[0], en[0]))
        gm[s] = vals
    smp = templates.samples
    if stability:
        poles = closed_loop_poles(design, smp["omega_o"], smp["a"], smp["b"], b0, discretization,
                                  templates.feedback, smp.get("inner"))
        max_pole = float(np.max(np.abs(poles)))
    else:
        max_pole = float("nan")
    ng = float("nan")
    if noise_templates is not None:
        ng = float(noise_gain(noise_templates, C_response(design, noise_templates.omega)))
    sdb, sdeg = template_spread(templates.P, templates.nominal)
    return QFTCheck(omega=w, margins=margins, gain_margins=gm, nominal_L=C * templates.nominal,
                    stable=bool(max_pole < 1.0) if stability else True, max_pole=max_pole,
                    plants=templates.plants, model=templates.model, noise_gain=ng, spread_db=sdb,
                    spread_deg=sdeg, input_gain=(float(smp["b"].min()), float(smp["b"].max())))
