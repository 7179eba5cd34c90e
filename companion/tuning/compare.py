"""A loop's design beside another on the metrics ``tune auto`` trades: is the tuned design better than its base?

The metrics, each for one loop of a parameter set, on the same templates and checks as ``tune qft``:

* ``worst_margin_db``: the smallest signed margin over the loop's QFT bounds, eq. (38)-(47) (robust stability,
  output and input disturbance, tracking) and the limit specifications ``tune auto`` constrains the loop by
  (:mod:`companion.tuning.cascade`); >= 0 exactly when every one is met;
* ``worst_margin_b_db``: the same with the plant gain b uncertain (the spec's ``qft.input_gain``, or, when that
  is null, ``inertia``: b = m_nom / m, J_nom / J, :mod:`companion.tuning.spec`);
* ``step_iae``: the predicted IAE, eq. (49), of the nominal unit reference step of Phi, eq. (45), on the exact
  sampled loop (the speed ``tune auto`` caps or minimizes);
* ``noise_gain``: max |u / n|, measurement noise -> plant input over the noise band of eq. (37) up to pi/T;
* ``noise_command``: the peak of the position-noise -> attitude-command path (``cascade.noise_command``, when the
  spec turns it on), the pair being this loop and the other loop of the same parameter set.

Margins are larger-is-better, the others smaller-is-better; differences within ``MARGIN_TIE_DB`` (margins, the
search's default ``resolution_db``) or ``RELATIVE_TIE`` (1 %, the others) are ties.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from .cascade import design_of, limit_checks
from .models import step_iae_predictor
from .qft import QFTCheck, check_design, make_templates, noise_frequencies

__all__ = ["DesignMetrics", "METRICS", "MARGIN_TIE_DB", "RELATIVE_TIE", "limits_on", "check_loop",
           "predicted_step_iae", "with_input_gain", "design_metrics", "compare", "verdict"]

METRICS = {"worst_margin_db": "max", "worst_margin_b_db": "max", "step_iae": "min", "noise_gain": "min",
           "noise_command": "min"}
MARGIN_TIE_DB = 0.01
RELATIVE_TIE = 0.01


def limits_on(spec, loop: str) -> bool:
    """Whether any limit specification of ``spec`` concerns ``loop``."""
    return spec.loop(loop).qft.actuator.u_max > 0 or spec.cascade.ratio > 0 or spec.cascade.noise_command > 0


def check_loop(spec, params, loop: str, intervals: dict) -> tuple:
    """(design, templates, QFTCheck) of ``loop`` of ``params`` against ``spec``, the limit specifications in
    ``QFTCheck.limits``; ``intervals``: loop -> the admissible omega_o interval of eq. (36)-(37)."""
    tuning = spec.loop(loop)
    lp = getattr(params, loop)
    T = params.T
    d = design_of(lp, T)
    kw = dict(b0=lp.eso.b0, discretization=lp.eso.discretization, feedback=lp.gpc.feedback)
    tp = make_templates(tuning, lp.eso.omega_o, intervals[loop], T, **kw)
    tn = make_templates(tuning, lp.eso.omega_o, intervals[loop], T, omega=noise_frequencies(tuning.eso.omega_n, T),
                        noise=True, **kw)
    chk = check_design(d, tp, tuning.qft, lp.eso.b0, lp.eso.discretization, noise_templates=tn)
    if limits_on(spec, loop):
        chk.limits = limit_checks(spec, params, loop, intervals)
    return d, tp, chk


def predicted_step_iae(tuning, lp, T: float) -> float:
    """Eq. (49) of the unit step of Phi, eq. (45), exact sampled loop, nominal plant (the ``search.horizon``)."""
    d = design_of(lp, T)
    q, t = d.Q_poly, d.T_poly
    predict = step_iae_predictor(tuning.plant.nominal_a, lp.eso.b0, T, lp.eso.discretization, lp.gpc.feedback,
                                 tuning.search.horizon)
    return float(predict(lp.eso.omega_o, [q[0]], [q[1]], [t[1]], [d.P])[0])


def with_input_gain(spec):
    """``spec`` with the plant gain b uncertain in both loops (each loop's ``qft.input_gain``, else inertia)."""
    def loop(t):
        return replace(t, qft=replace(t.qft, input_gain=t.qft.input_gain or "inertia"))
    return replace(spec, position=loop(spec.position), attitude=loop(spec.attitude))


@dataclass(frozen=True)
class DesignMetrics:
    """One loop's design on the metrics of the module docstring (worst_*: (spec, rad/s, dB))."""

    met: bool
    worst: tuple
    met_b: bool
    worst_b: tuple
    step_iae: float
    noise_gain: float
    noise_command: float = math.nan

    def value(self, metric: str) -> float:
        if metric == "worst_margin_db":
            return self.worst[2]
        if metric == "worst_margin_b_db":
            return self.worst_b[2]
        return getattr(self, metric)

    def as_json(self) -> dict:
        d = asdict(self)
        for key in ("worst", "worst_b"):
            s, w, m = d[key]
            d[key] = {"spec": s, "omega": float(w), "margin_db": float(m)}
        d["noise_command"] = None if not math.isfinite(self.noise_command) else self.noise_command
        return d


def _judged(chk: QFTCheck, limits) -> tuple[bool, tuple]:
    """(met, worst) over the loop's bounds and the limit specifications named in ``limits`` (None: all)."""
    if limits is not None:
        chk = replace(chk, limits={k: v for k, v in chk.limits.items() if k in limits})
    return chk.met, chk.worst()


def design_metrics(spec, params, loop: str, intervals: dict, limits=None, check=None) -> DesignMetrics:
    """The metrics of ``loop`` of ``params``; ``limits``: the names of the limit specifications judged (the ones
    ``tune auto`` constrains the loop by; None: every one that is on); ``check``: the loop's
    :func:`check_loop` result against ``spec`` where the caller has it already."""
    chk = check if check is not None else check_loop(spec, params, loop, intervals)[2]
    _, _, chk_b = check_loop(with_input_gain(spec), params, loop, intervals)
    met, worst = _judged(chk, limits)
    met_b, worst_b = _judged(chk_b, limits)
    nc = chk.limits.get("noise_command")
    return DesignMetrics(met=met, worst=worst, met_b=met_b, worst_b=worst_b,
                         step_iae=predicted_step_iae(spec.loop(loop), getattr(params, loop), params.T),
                         noise_gain=float(chk.noise_gain),
                         noise_command=float(nc.detail["peak_gain"]) if nc is not None else math.nan)


def _better(metric: str, base: float, tuned: float) -> str:
    if not (math.isfinite(base) and math.isfinite(tuned)):
        return "n/a"
    tie = MARGIN_TIE_DB if METRICS[metric] == "max" else RELATIVE_TIE * max(abs(base), abs(tuned))
    if abs(tuned - base) <= tie:
        return "equal"
    return "tuned" if (tuned > base) == (METRICS[metric] == "max") else "base"


def compare(base: DesignMetrics, tuned: DesignMetrics) -> dict:
    """metric -> {"base", "tuned", "better": "tuned" | "base" | "equal" | "n/a"}."""
    out = {}
    for metric in METRICS:
        b, t = float(base.value(metric)), float(tuned.value(metric))
        out[metric] = {"base": b if math.isfinite(b) else None, "tuned": t if math.isfinite(t) else None,
                       "better": _better(metric, b, t)}
    return out


def verdict(rows: dict, base_met: bool) -> str:
    """One sentence: on which metrics the tuned design is better, worse, equal."""
    names = {"worst_margin_db": "worst-case margin", "worst_margin_b_db": "worst-case margin with b uncertain",
             "step_iae": "step IAE", "noise_gain": "noise gain", "noise_command": "noise to command"}
    by = {k: [names[m] for m, r in rows.items() if r["better"] == k] for k in ("tuned", "base", "equal")}
    if not by["tuned"]:
        head = "not better than the base design on any metric"
    else:
        head = "better than the base design on " + ", ".join(by["tuned"])
    tail = "".join(f"; {w} on " + ", ".join(by[k]) for k, w in (("base", "worse"), ("equal", "equal")) if by[k])
    return head + tail + ("" if base_met else " (the base design misses the specification)")
