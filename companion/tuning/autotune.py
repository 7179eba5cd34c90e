"""Automatic ADRC-GPC tuning by QFT (beyond the paper's hand loop shaping, Section IV-C-3).

The search space is lambda (log10 grid), alpha, the horizons (N, Nu) and,
when the templates use the design bandwidth (``template_omega_o: design``),
omega_o inside the admissible interval of eq. (36)-(37).  With the paper's
template set (``interval``: omega_o is part of the uncertainty) every margin
is independent of the design omega_o, so omega_o keeps the base value
(brought inside the interval if it lies outside by more than 1 %).

Every candidate must meet every bound of :func:`companion.tuning.qft.check_design`
(three bounds at each design frequency, robust stability at the extra ones,
tracking) and have a stable sampled closed loop over the template.  The QFT
bounds do not see two things a flight does, so they are capped:

* cost of feedback: the noise gain, max |u / n| from measurement noise to
  the plant input (sampled loop, GPC loop closed) over the noise band of
  eq. (37) (Omega_n, up to pi/T) -- without this cap the largest-margin
  design has four times the paper's controller gain and diverges under the
  Table 3 measurement noise;
* speed: the predicted IAE (eq. (49)) of the nominal unit step of Phi,
  eq. (45), on the exact sampled loop (it reproduces the runner's set-point
  IAE to 1e-7) -- without it the largest-margin design is 30 % slower,
  because F_p = P / Q has its pole at C's zero.

Both caps default to the base parameters' values (the paper's, unless
``--params`` names others).  Objectives (``search.objective``):

* ``margin`` (position default): the largest worst-case margin.  Some
  margins are the same for every GPC design (|Phi(0)| = |T(0)| = 1 fix the
  low-frequency tracking and stability slack), so ties are broken
  lexicographically: sort each design's margins ascending and compare in
  that order at ``resolution_db`` (max-min, then the next-worst, ...).  The
  base design competes and wins ties, so the result is never worse than the
  base; for the paper's position loop it is the paper's design itself (no
  searched design beats it on margin without more noise gain or a slower step).
* ``speed`` (attitude default): the smallest predicted step IAE with every
  margin >= ``min_margin_db``, ties by margin.
* ``noise``: the smallest noise gain with every margin >= ``min_margin_db``
  and the step IAE capped (as for ``margin``), ties by margin.
* ``disturbance``: the fastest observer, the largest omega_o with every
  margin >= ``min_margin_db`` and both caps met, ties by step IAE, then by
  margin.  In ADRC the observer's bandwidth is the disturbance rejection's
  (eq. (11): z3 follows the total disturbance through omega_o^3 / (s +
  omega_o)^3), which the nominal step of ``speed`` does not excite.

:mod:`companion.tuning.compare` sets the result beside the base design on the
three metrics (worst-case margin, also with the plant gain b uncertain; step
IAE; noise gain) and says which is better.

Speed: G does not depend on lambda, so one SVD of G per (N, Nu) gives the
gain rows of every lambda, and alpha only moves the first coefficients of Q
and P (F_alpha enters eq. (32) linearly) (:func:`gpc_family`); margins, noise
gains and step responses are evaluated for all candidates at once.  A coarse grid is refined ``refine`` times around the
best candidates; the winner is re-designed with
:func:`companion.control.gpc.design_gpc` and checked again.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from companion.control.gpc import GPCDesign, design_gpc, double_integrator_diophantine

from .eso_select import ESOInterval, select_omega_o
from .models import C_response, step_iae_predictor
from .cascade import actuator_margins, cascade_frequencies, limit_frequencies, position_limit_margins
from .qft import QFTCheck, SPEC_EQUATION, SPECS, check_design, closed_loop_margins, make_templates, \
    noise_frequencies, noise_gain, spec_path, tracking_margins

__all__ = ["TuneResult", "Infeasible", "gpc_family", "rank_margins", "autotune"]


class Infeasible(Exception):
    """No searched parameter set meets every bound: the message names the bound and the frequency."""

    def __init__(self, message: str, worst: tuple = ("", float("nan"), float("nan")), params: dict | None = None):
        super().__init__(message)
        self.worst = worst
        self.params = params or {}


def _fmt_params(params: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in params.items())


@dataclass
class TuneResult:
    loop: str
    params: object            # the tuned PositionLoopParams / AttitudeLoopParams
    design: GPCDesign
    check: QFTCheck
    interval: ESOInterval
    candidates: int
    seconds: float


@functools.lru_cache(maxsize=32)
def _svd(T: float, N: int, Nu: int):
    """The Diophantine solutions of eq. (20) and the SVD of G (N x Nu lower-triangular Toeplitz of g_j)."""
    dio = double_integrator_diophantine(T, N)
    g = dio.g
    G = np.zeros((N, Nu))
    for i in range(Nu):
        G[i:, i] = g[: N - i]
    U, sv, Vt = np.linalg.svd(G, full_matrices=False)
    return dio, U, sv, Vt


def gpc_family(T: float, N: int, Nu: int, lams, alphas):
    """(q0, q1, t1, P), each (n_lambda, n_alpha), of eq. (32) for every (lambda, alpha): design_gpc batched.

    Q(z^-1) = h^T (F(z^-1) - F_alpha) and P = h^T (1 - F_alpha), F_alpha = [alpha, ..., alpha^N]: alpha
    moves only q0 and P.  The same eq. (22)-(28) as :func:`companion.control.gpc.design_gpc` (G, F, H from
    :func:`companion.control.gpc.double_integrator_diophantine`), with the gain rows of all lambdas from one
    SVD of G:  h(lambda) = U diag(s / (s^2 + lambda)) V^T e1  (no normal equations, so no squared
    condition number).  Tested equal to design_gpc.
    """
    dio, U, sv, Vt = _svd(float(T), int(N), int(Nu))
    lams = np.atleast_1d(np.asarray(lams, float))
    alphas = np.atleast_1d(np.asarray(alphas, float))
    coef = sv[None, :] / (sv[None, :] ** 2 + lams[:, None]) * Vt[None, :, 0]      # (n_lambda, Nu)
    H = U @ coef.T                                                               # (N, n_lambda): h(lambda)
    Fm = np.array(dio.F)                                   # (N, 2): F_j = (j + 1) - j z^-1
    Hm = np.array(dio.H)[:, 0]                             # (N,): H_j = j T^2 / 2
    j = np.arange(1, N + 1)
    Salpha = (alphas[:, None] ** j[None, :]) @ H          # (n_alpha, n_lambda): h^T F_alpha
    q0 = (Fm[:, 0] @ H)[:, None] - Salpha.T
    q1 = np.broadcast_to((Fm[:, 1] @ H)[:, None], q0.shape)
    t1 = np.broadcast_to((Hm @ H)[:, None], q0.shape)
    P = H.sum(axis=0)[:, None] - Salpha.T
    return q0, q1, t1, P


def _responses(q0, q1, t1, P, w, T):
    zi = np.exp(-1j * np.asarray(w, float) * T)[None, :]
    Q = q0[:, None] + q1[:, None] * zi
    C = Q / (1.0 + t1[:, None] * zi)
    Fp = P[:, None] / Q
    return C, Fp


def _margin_matrix(templates, qft, C, Fp, mask_all):
    """Candidates x margins: stability at every template frequency, the others at the design frequencies
    (``mask_all``), each computed only where it is used (elementwise per frequency: the same bits)."""
    P, Py, w = templates.P, templates.Py, templates.omega
    cols = [closed_loop_margins(P, C, qft, w, Py, specs=("stability",))["stability"]]
    Pm, Pym, wm, Cm = P[mask_all], None if Py is None else Py[mask_all], w[mask_all], C[:, mask_all]
    at = closed_loop_margins(Pm, Cm, qft, wm, Pym, specs=SPECS[1:])
    cols += [at[s] for s in SPECS[1:]]
    if qft.tracking:
        cols.append(tracking_margins(Pm, Cm, Fp[:, mask_all], qft, wm, Pym))
    return np.concatenate(cols, axis=1)


def rank_margins(M: np.ndarray, resolution: float) -> np.ndarray:
    """Indices of the rows of M (candidates x margins) from best to worst (lexicographic max-min)."""
    S = np.sort(np.where(np.isfinite(M), M, -np.inf), axis=1)
    Qz = np.floor(S / resolution)
    keys = [-Qz[:, i] for i in range(S.shape[1] - 1, -1, -1)]
    return np.lexsort(keys)


def _log_grid(lo: float, hi: float, n: int) -> np.ndarray:
    """n values from lo to hi in equal ratios, each from the C library's pow (not numpy's SIMD log and exp, whose
    last bit depends on the CPU's instruction set): the grid, and so the design file, is the same on every host."""
    ratio = hi / lo
    return np.array([lo] + [lo * ratio ** (i / (n - 1)) for i in range(1, n - 1)] + [hi])


def _clamp_omega_o(wo: float, iv: ESOInterval) -> float:
    lo, hi = iv.omega_o_min, iv.omega_o_max
    if lo * 0.99 <= wo <= hi * 1.01:
        return wo
    return min(max(wo, lo), hi)


@dataclass
class _Row:
    margins: np.ndarray
    iae: float
    omega_o: float
    N: int
    Nu: int
    log_lam: float
    alpha: float
    noise: float = math.nan

    def params(self) -> dict:
        return {"omega_o": self.omega_o, "N": self.N, "Nu": self.Nu, "lam": 10.0 ** self.log_lam, "alpha": self.alpha}


def _rank(rows: list, objective: str, min_margin: float, resolution: float, iae_digits: int = 9) -> list:
    """Rows from best to worst.  margin: lexicographic max-min.  speed (noise, disturbance): feasible (every
    margin >= min_margin) first, by step IAE (by noise gain; by omega_o, largest first, then step IAE); the
    infeasible ones after, by lexicographic max-min."""
    if not rows:
        return []
    M = np.array([r.margins for r in rows])
    order = rank_margins(M, resolution)
    if objective == "margin":
        return [rows[i] for i in order]
    worst = np.nanmin(np.where(np.isfinite(M), M, np.nan), axis=1)
    rank = np.empty(len(rows), int)
    rank[order] = np.arange(len(rows))
    feas = [i for i in range(len(rows)) if worst[i] >= min_margin]
    keys = {"speed": lambda i: (round(rows[i].iae, iae_digits),),
            "noise": lambda i: (rows[i].noise,),
            "disturbance": lambda i: (-rows[i].omega_o, round(rows[i].iae, iae_digits))}
    key = keys[objective]
    feas.sort(key=lambda i: (*key(i), rank[i]))
    infeas = [i for i in order if worst[i] < min_margin]
    return [rows[i] for i in feas] + [rows[i] for i in infeas]


def autotune(tuning, base, T: float, loop: str = "position", progress=None, cascade=None,
             attitude=None) -> TuneResult:
    """Search GPC (and ESO) parameters for a loop; ``base`` is its PositionLoopParams / AttitudeLoopParams.

    The limit specifications (:mod:`companion.tuning.cascade`) are constraints: the loop's actuator limit
    (``tuning.qft.actuator``), and for the position loop, when ``cascade`` (a CascadeSpec) turns them on,
    the time-scale separation and the noise -> attitude command cap against the given attitude loop
    (``attitude``, a :class:`companion.tuning.cascade.AttitudeSide` on the cascade grid).

    Raises :class:`Infeasible` (the message names the bound and the frequency) when no candidate
    meets every bound under the caps.
    """
    t_start = time.perf_counter()
    qft = tuning.qft
    srch = tuning.search
    objective = srch.objective
    b0 = base.eso.b0
    disc = base.eso.discretization
    fb = base.gpc.feedback
    iv = select_omega_o(tuning, loop, b0)
    interval = (iv.omega_o_min, iv.omega_o_max)
    base_wo = _clamp_omega_o(base.eso.omega_o, iv)
    if qft.template_omega_o == "design":
        spaced = _log_grid if srch.omega_o_spacing == "log" else np.linspace
        wos = spaced(iv.omega_o_min, iv.omega_o_max, srch.omega_o) if srch.omega_o > 1 else \
            np.array([0.5 * (iv.omega_o_min + iv.omega_o_max)])
        wos = np.unique(np.append(wos, base_wo))
    else:
        wos = np.array([base_wo])
    pairs = [(N, Nu) for N in sorted(set(srch.N)) for Nu in sorted(set(srch.Nu)) if Nu <= N]
    log_lam = np.linspace(math.log10(srch.lam[0]), math.log10(srch.lam[1]), srch.lam_points)
    alphas = np.linspace(srch.alpha[0], srch.alpha[1], srch.alpha_points)
    d_ll = log_lam[1] - log_lam[0] if log_lam.size > 1 else 1.0
    d_al = alphas[1] - alphas[0] if alphas.size > 1 else 0.1
    w_noise = noise_frequencies(tuning.eso.omega_n, T)

    templates_by_wo = {}
    limit_templates = {}
    actuator = qft.actuator if qft.actuator.u_max > 0 else None
    with_cascade = loop == "position" and cascade is not None and attitude is not None and \
        (cascade.ratio > 0 or cascade.noise_command > 0)
    for wo in wos:
        tp = make_templates(tuning, float(wo), interval, T, b0=b0, discretization=disc, feedback=fb)
        tn = make_templates(tuning, float(wo), interval, T, omega=w_noise, b0=b0, discretization=disc,
                            feedback=fb, noise=True)
        mask_all = np.array([any(np.isclose(x, f) for f in qft.frequencies) for x in tp.omega])
        templates_by_wo[float(wo)] = (tp, tn, mask_all)
        lt = {}
        if actuator is not None:
            lt["actuator"] = make_templates(tuning, float(wo), interval, T, omega=limit_frequencies(T, actuator.points),
                                            b0=b0, discretization=disc, feedback=fb, noise=True)
        if with_cascade:
            lt["cascade"] = make_templates(tuning, float(wo), interval, T, omega=cascade_frequencies(T, cascade.points),
                                           b0=b0, discretization=disc, feedback=fb, noise=True)
        limit_templates[float(wo)] = lt

    def limit_margin(wo, q0, q1, t1, P):
        """The worst dB slack over the limit specifications that are on, per candidate (n,); +inf if none."""
        worst = np.full(np.size(q0), np.inf)
        lt = limit_templates[float(wo)]
        if "actuator" in lt:
            C, Fp = _responses(q0, q1, t1, P, lt["actuator"].omega, T)
            worst = np.minimum(worst, actuator_margins(C, Fp, lt["actuator"], actuator).min(axis=1))
        if "cascade" in lt:
            C, _ = _responses(q0, q1, t1, P, lt["cascade"].omega, T)
            m = position_limit_margins(C, lt["cascade"], attitude, cascade, getattr(base, "tilt_filter", 0.0))
            for key in ("cascade", "noise_command"):
                if key in m:
                    worst = np.minimum(worst, m[key] if m[key].ndim == 1 else m[key].min(axis=1))
        return worst

    # Speed: the predicted IAE of the nominal unit step (exact sampled loop, eq. (45), (49)).
    predicted_iae = step_iae_predictor(tuning.plant.nominal_a, b0, T, disc, fb, srch.horizon)

    # The base design fixes the caps (unless given explicitly): cost of feedback and speed.
    g = base.gpc
    base_design = design_gpc(T, g.N, g.Nu, g.lam, g.alpha)
    bq, bt = base_design.Q_poly, base_design.T_poly
    _, tn_b, _ = templates_by_wo[float(base_wo)]
    base_noise = float(noise_gain(tn_b, C_response(base_design, tn_b.omega)))
    base_iae = float(predicted_iae(base_wo, [bq[0]], [bq[1]], [bt[1]], [base_design.P])[0])
    cap = srch.noise_gain if srch.noise_gain > 0 else base_noise
    iae_cap = srch.step_iae if srch.step_iae > 0 else (math.inf if objective == "speed" else base_iae)
    cap_tol = cap * (1.0 + 1e-9)
    iae_tol = iae_cap * (1.0 + 1e-6)

    n_eval = 0
    lowest = {"noise": (math.inf, None), "iae": (math.inf, None)}
    best_limit = [-math.inf, None]

    def evaluate(wo, N, Nu, lls, als) -> list:
        """Rows of the (lambda, alpha) candidates within the caps."""
        nonlocal n_eval
        tp, tn, mask_all = templates_by_wo[float(wo)]
        out = []
        lls = np.atleast_1d(np.asarray(lls, float))
        fam = gpc_family(T, N, Nu, 10.0 ** lls, als)
        q0, q1, t1, P = (v.ravel() for v in fam)
        ll_of = np.repeat(lls, als.size)
        al_of = np.tile(als, lls.size)
        Cn, _ = _responses(q0, q1, t1, P, tn.omega, T)
        ng = noise_gain(tn, Cn)
        n_eval += ng.size
        i = int(np.argmin(ng))
        if ng[i] < lowest["noise"][0]:
            lowest["noise"] = (float(ng[i]), _Row(None, math.nan, float(wo), N, Nu, float(ll_of[i]), float(al_of[i])))
        keep = ng <= cap_tol
        if not keep.any():
            return out
        iae = np.full(ng.size, np.inf)
        iae[keep] = predicted_iae(wo, q0[keep], q1[keep], t1[keep], P[keep])
        i = int(np.argmin(iae))
        if iae[i] < lowest["iae"][0]:
            lowest["iae"] = (float(iae[i]), _Row(None, math.nan, float(wo), N, Nu, float(ll_of[i]), float(al_of[i])))
        keep &= iae <= iae_tol
        if not keep.any():
            return out
        if limit_templates[float(wo)]:
            idx = np.flatnonzero(keep)
            lm = np.full(ng.size, -np.inf)
            for chunk in np.array_split(idx, max(1, idx.size // 128)):
                lm[chunk] = limit_margin(wo, q0[chunk], q1[chunk], t1[chunk], P[chunk])
            i = int(np.argmax(lm))
            if lm[i] > best_limit[0]:
                best_limit[:] = [float(lm[i]), _Row(None, math.nan, float(wo), N, Nu, float(ll_of[i]), float(al_of[i]))]
            keep &= lm >= 0.0
            if not keep.any():
                return out
        idx = np.flatnonzero(keep)
        for chunk in np.array_split(idx, max(1, idx.size // 512)):
            C, Fp = _responses(q0[chunk], q1[chunk], t1[chunk], P[chunk], tp.omega, T)
            M = _margin_matrix(tp, qft, C, Fp, mask_all)
            out.extend(_Row(M[k], float(iae[c]), float(wo), N, Nu, float(ll_of[c]), float(al_of[c]), float(ng[c]))
                       for k, c in enumerate(chunk))
        return out

    def top(rows, n):
        return _rank(rows, objective, srch.min_margin_db, srch.resolution_db, srch.iae_digits)[:n]

    pool = []
    # The base design competes too (first, so that it wins ties): auto never returns a worse one.
    base_limit = float(limit_margin(base_wo, *(np.array([v]) for v in (bq[0], bq[1], bt[1], base_design.P)))[0])
    if base_noise <= cap_tol and base_iae <= iae_tol and base_limit >= 0.0:
        tp, _, mask_all = templates_by_wo[float(base_wo)]
        C = C_response(base_design, tp.omega)[None]
        Fp = (base_design.P / (bq[0] + bq[1] * np.exp(-1j * tp.omega * T)))[None]
        pool.append(_Row(_margin_matrix(tp, qft, C, Fp, mask_all)[0], base_iae, float(base_wo), g.N, g.Nu,
                         math.log10(g.lam), g.alpha, base_noise))

    for wo in wos:
        for N, Nu in pairs:
            pool.extend(top(evaluate(wo, N, Nu, log_lam, alphas), 2))
        if progress:
            progress(f"{loop}: coarse grid done for omega_o = {wo:.4g} ({n_eval} candidates)")
    if not pool:
        if best_limit[1] is not None:
            v, r = best_limit
            names = " and ".join(n for n, on in (("qft.actuator", actuator is not None),
                                                 ("cascade", with_cascade)) if on)
            raise Infeasible(f"{loop}: no candidate within the noise and speed caps meets the limit specifications "
                             f"({names}): best worst-case slack {v:.2f} dB at " + _fmt_params(r.params()))
        if lowest["iae"][1] is not None:
            v, r = lowest["iae"]
            raise Infeasible(f"{loop}.search.step_iae: no candidate within the noise cap {cap:.4g} keeps the "
                             f"predicted step IAE at or below {iae_cap:.4g} (lowest found {v:.4g} at "
                             + _fmt_params(r.params()) + ")")
        v, r = lowest["noise"]
        raise Infeasible(f"{loop}.search.noise_gain: no candidate keeps the noise gain max|u/n| over "
                         f"{w_noise[0]:.4g}..{w_noise[-1]:.4g} rad/s at or below {cap:.4g} (lowest found "
                         f"{v:.4g} at " + _fmt_params(r.params()) + ")")

    seeds = top(pool, 4)
    step_ll, step_al = d_ll, d_al
    for _ in range(srch.refine):
        for r in seeds:
            lls = r.log_lam + step_ll * np.linspace(-1.0, 1.0, 9)
            lls = lls[(lls >= log_lam[0] - 1e-12) & (lls <= log_lam[-1] + 1e-12)]
            als = np.unique(np.clip(r.alpha + step_al * np.linspace(-1.0, 1.0, 9), srch.alpha[0], srch.alpha[1]))
            pool.extend(top(evaluate(r.omega_o, r.N, r.Nu, lls, als), 2))
        seeds = top(pool, 4)
        step_ll /= 4.0
        step_al /= 4.0
    if progress:
        progress(f"{loop}: refinement done ({n_eval} candidates)")
    ranked = top(pool, len(pool))

    def verify(r: _Row):
        design = design_gpc(T, r.N, r.Nu, 10.0 ** r.log_lam, r.alpha)
        tp, tn, _ = templates_by_wo[float(r.omega_o)]
        return design, check_design(design, tp, qft, b0, disc, noise_templates=tn)

    chosen = None
    # In rank order, the first whose sampled closed loop is stable for every template (the QFT bounds are checked
    # on a frequency grid; an inner loop's resonance can fall between its points).
    for r in ranked[:500]:
        design, chk = verify(r)
        if chk.stable:
            chosen = (r, design, chk)
            break
    if chosen is None:
        r = ranked[0]
        design, chk = verify(r)
        raise Infeasible(f"{loop}: the sampled closed loop is unstable (max |pole| {chk.max_pole:.4f}) for the "
                         "best candidates; best candidate " + _fmt_params(r.params()), ("stability", math.nan, 0.0),
                         r.params())
    r, design, chk = chosen
    spec, w, m = chk.worst()
    need = 0.0 if objective == "margin" else srch.min_margin_db
    if not chk.met or m < need:
        caps = f"noise gain <= {cap:.4g}" + (f", step IAE <= {iae_cap:.4g}" if math.isfinite(iae_cap) else "")
        raise Infeasible(f"{spec_path(loop, spec)}: the {spec} bound {SPEC_EQUATION[spec]} cannot be met at "
                         f"w = {w:g} rad/s: best margin {m:.2f} dB (needed {need:g}) over the search space with "
                         f"{caps} (best candidate " + _fmt_params(r.params()) + ")", (spec, w, m), r.params())
    params = replace(base, controller="adrc-gpc",
                     eso=replace(base.eso, omega_o=float(r.omega_o)),
                     gpc=replace(base.gpc, N=int(r.N), Nu=int(r.Nu), lam=float(10.0 ** r.log_lam),
                                 alpha=float(r.alpha)))
    chk.extra.update({"objective": objective, "noise_gain_cap": cap, "base_noise_gain": base_noise,
                      "step_iae_cap": iae_cap, "base_step_iae": base_iae, "step_iae": r.iae,
                      "base_kept": bool(r.N == g.N and r.Nu == g.Nu and r.alpha == g.alpha
                                        and abs(r.log_lam - math.log10(g.lam)) < 1e-12
                                        and r.omega_o == float(base.eso.omega_o))})
    return TuneResult(loop=loop, params=params, design=design, check=chk, interval=iv, candidates=n_eval,
                      seconds=time.perf_counter() - t_start)
