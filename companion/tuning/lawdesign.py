"""ADRC's and PID's own position designs, on the templates ADRC-GPC is designed on (``tune auto --law``).

:mod:`companion.tuning.autotune` designs ADRC-GPC's GPC and ESO by the QFT bounds of eq. (38)-(47).  ADRC
(eq. (12): u0 = w_c^2 (r - z1) - 2 w_c z2 on the ESO's estimates) and the PID of
:class:`companion.control.laws.PIDController` (parallel, on the error, rectangular integral, backward-difference
derivative) are designed here against the same plant set, inner-loop channels included
(:func:`companion.tuning.models.inner_zoh_plant`), each by the bounds that do not depend on the GPC's
two-degree-of-freedom structure, checked exactly on the sampled closed loop of every template plant:

* robust stability, eq. (38): |T(jw)| = |L / (1 + L)| <= W_s at every frequency of the spec;
* output disturbance rejection, eq. (40): |S(jw)| <= delta_2(w) at the spec's bound frequencies;
* the closed loop's poles inside the unit circle for every template (QFT's bounds are checked on a grid).

Among the candidates that meet all three, the fastest: the smallest IAE (eq. (49), ``search.horizon`` s) of
the nominal plant's unit reference step plus that of its answer to a unit step disturbance at the plant's input
(how a hold recovers: a loop can follow a reference quickly through a zero and still settle slowly).  ADRC shares the loop's ESO (one ``eso`` block per loop: ADRC-GPC's
design) or gets its own (w_o a multiple of w_c), and gets its own w_c; the PID gets kp, ki, kd per axis, x and y on the tilt channels' templates and
z on the thrust channel's (with an ideal inner loop, every axis on the plant set's templates).  The loop here
breaks at the measurement: S is the response of the measured output to an output disturbance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..control.portable import matvec
from .models import inner_zoh_plant, sampled_open_loop, siso_response, zoh_plant
from .spec import plant_samples

__all__ = ["LawDesign", "design_adrc", "design_pid"]


@dataclass
class LawDesign:
    law: str
    params: dict             # {"omega_c", "omega_o"} or {"x": {kp, ki, kd}, ...}
    margins: dict            # per axis group: worst |T| / W_s and |S| / delta2 (<= 1 meets), max |pole|
    step_iae: dict
    candidates: int
    met: bool = True         # every group meets the bounds (else: the candidate closest to them, reported)


CLOSEST_TIE = 1.1     # candidates missing the bounds by at most 10 % (0.8 dB) more than the closest are its ties


def _choose(rows):
    """rows (ratio, iae, params, margins): the fastest of those meeting every bound (ratio <= 1, stable), else
    the fastest of those closest to the bounds (within ``CLOSEST_TIE`` of the smallest ratio: a design that
    misses by 2.1 or by 2.0 times is as far from the bound, and the closest alone can be one too slow to fly);
    (row, met)."""
    ok = [r for r in rows if r[0] <= 1.0]
    if ok:
        return min(ok, key=lambda r: r[1]), True
    closest = min(r[0] for r in rows)
    return min((r for r in rows if r[0] <= closest * CLOSEST_TIE), key=lambda r: r[1]), False


def _spec_frequencies(qft):
    w_all = np.array(sorted(set(qft.frequencies) | set(qft.stability_frequencies)), float)
    w_d2 = np.array(sorted(qft.frequencies), float)
    return w_all, w_d2


def _step_iaes(A, Br, C, n: int, T: float, Bd) -> np.ndarray:
    """(M,) per system of A (M, N, N), Br, Bd, C (M, N), all at once: the IAE of y's unit reference step (zero
    initial state) plus that of y's answer to a unit step of the plant-input disturbance ``Bd``, y's reference 0
    (how a hold recovers).  Each sum of products runs in :func:`~companion.control.portable.matvec`'s order and
    each IAE adds up period by period, so a system's figure does not depend on the others beside it."""
    A = np.ascontiguousarray(np.moveaxis(np.asarray(A, float), 0, -1))   # (N, N, M): one matrix per column
    Cc = np.asarray(C, float).T[None]                                     # (1, N, M)
    total = np.zeros(A.shape[-1])
    for B, ref in ((Br, 1.0), (Bd, 0.0)):
        B = np.asarray(B, float).T
        x = np.zeros_like(B)
        for _ in range(n):
            total += np.abs(ref - matvec(Cc, x)[0]) * T
            x = matvec(A, x) + B
    return total


def _with_step_iaes(rows, systems, n: int, T: float) -> list:
    """rows (ratio, None, params, margins) with the IAE of :func:`_step_iaes` filled in where ``systems`` (one per
    row: (A, Br, C, Bd) of the nominal plant, or None where the candidate is not ranked) has one, else inf."""
    ranked = [i for i, s in enumerate(systems) if s is not None]
    iae = np.full(len(rows), math.inf)
    if ranked:
        A, Br, C, Bd = (np.stack([systems[i][j] for i in ranked]) for j in range(4))
        iae[ranked] = _step_iaes(A, Br, C, n, T, Bd)
    return [(r[0], float(v), r[2], r[3]) for r, v in zip(rows, iae)]


def _groups(tuning, inner: bool):
    """{axis group: template sample dict}: x/y on the tilt channels, z on thrust when there is an inner loop."""
    smp = plant_samples(tuning.plant, tuning.qft.input_gain)
    if not inner or "inner" not in smp:
        return {"xyz": smp}
    names = smp["channel"]
    out = {}
    for group, mask in (("xy", np.isin(names, ["roll", "pitch", "tilt"])), ("z", names == "thrust")):
        if mask.any():
            out[group] = {k: (v[mask] if k != "inner" else [v[i] for i in np.flatnonzero(mask)])
                          for k, v in smp.items()}
    return out


def _plant(smp, T):
    if "inner" in smp:
        return inner_zoh_plant(smp["a"], smp["b"], smp["inner"], T)
    Ad, Bd = zoh_plant(smp["a"], smp["b"], T)
    return Ad, Bd, np.broadcast_to(np.array([1.0, 0.0]), (Ad.shape[0], 2))


def _check(A, Bn, C, Dn, qft, T, skip_state=None):
    """(worst |T| / W_s, worst |S| / delta2, max |pole|) over the templates of one closed loop batch (K, ...);
    ``skip_state``: a state no output sees and no input moves, left out of the poles (a PID's integrator at
    ki = 0)."""
    w_all, w_d2 = _spec_frequencies(qft)
    n_to_y = siso_response(A, Bn, C, Dn, w_all, T)          # measurement disturbance -> output
    S = 1.0 + n_to_y                                           # output disturbance -> measured output
    Tc = -n_to_y
    t_ratio = float(np.max(np.abs(Tc)) / qft.W_s)
    idx = np.searchsorted(w_all, w_d2)
    d2 = qft.delta2.magnitude(w_d2)
    s_ratio = float(np.max(np.abs(S[:, idx]) / d2[None, :]))
    if skip_state is not None:
        keep = [i for i in range(A.shape[-1]) if i != skip_state]
        A = A[:, keep][:, :, keep]
    pole = float(np.max(np.abs(np.linalg.eigvals(A))))
    return t_ratio, s_ratio, pole


def _nominal_index(smp) -> int:
    """The template closest to the middle of the plant set (b, inertia)."""
    b, m = smp["b"], smp["inertia"]
    d = ((b - np.median(b)) / (np.ptp(b) or 1.0)) ** 2 + ((m - np.median(m)) / (np.ptp(m) or 1.0)) ** 2
    return int(np.argmin(d))


# ---------------------------------------------------------------------------------------------------- ADRC
def _adrc_loop(smp, omega_o, b0, T, disc, wc):
    A6, B6, C6, D6 = sampled_open_loop(smp["a"], smp["b"], omega_o, b0, T, disc, smp.get("inner"))
    n = A6.shape[1] - 4
    kp, kd = wc * wc, 2 * wc
    Zrow = kp * A6[:, n, :] + kd * A6[:, n + 1, :]             # kp z1 + kd z2 in the state
    Ln = kp * B6[:, n, 1] + kd * B6[:, n + 1, 1]
    B0 = B6[:, :, 0]
    A = A6 - np.einsum("ki,kj->kij", B0, Zrow)
    Br = B0 * kp
    Bn = B6[:, :, 1] - B0 * Ln[:, None]
    Bdist = np.zeros_like(B0)
    Bdist[:, :n] = B0[:, :n] * b0              # a disturbance at the plant's input (u0 / b0 enters as B0)
    return A, Br, Bn, C6[:, 0, :], np.zeros(A.shape[0]), Bdist


OBSERVER_RATIOS = (None, 2.0, 3.0, 5.0, 8.0)     # ADRC's omega_o / omega_c tried; None: the loop's ESO (shared)


def design_adrc(tuning, base, T: float) -> LawDesign:
    """ADRC's own design on the templates (all axes together): w_c, and its ESO's w_o as a multiple of w_c
    (the usual w_o = 2..10 w_c of linear ADRC) or the loop's ESO (``base.eso``, ADRC-GPC's) as it is.  The w_o
    chosen is written out either way, so the design keeps the observer it was made with when ADRC-GPC's ESO is
    designed again (the x500's: companion/airframes/x500.yaml)."""
    qft = tuning.qft
    smp = plant_samples(tuning.plant, qft.input_gain)
    wcs = np.geomspace(0.1, 20.0, 30)
    k0 = _nominal_index(smp)
    n_iae = int(round(tuning.search.horizon / T))
    e = base.eso
    rows, systems = [], []
    for wc in wcs:
        for ratio_o in OBSERVER_RATIOS:
            wo = e.omega_o if ratio_o is None else float(ratio_o * wc)
            A, Br, Bn, C, Dn, Bdist = _adrc_loop(smp, wo, e.b0, T, e.discretization, float(wc))
            t_r, s_r, pole = _check(A, Bn, C, Dn, qft, T)
            ratio = max(t_r, s_r) if pole < 1.0 else math.inf
            systems.append((A[k0], Br[k0], C[k0], Bdist[k0]) if pole < 1.0 else None)
            params = {"omega_c": float(wc), "omega_o": float(wo)}
            rows.append((ratio, None, params, {"T/W_s": t_r, "S/delta2": s_r, "max_pole": pole}))
    (ratio, iae, params, m), met = _choose(_with_step_iaes(rows, systems, n_iae, T))
    if not math.isfinite(ratio):
        raise ValueError("no ADRC omega_c in 0.1..20 rad/s with any observer tried keeps every template's "
                         "closed loop stable")
    return LawDesign("adrc", params, {"xyz": m}, {"xyz": iae}, len(rows), met)


# ----------------------------------------------------------------------------------------------------- PID
def _pid_loop(Ad, Bd, c, T, kp, ki, kd):
    """Closed loop of the PID (laws.PIDController) on the plant: states [x, I(k-1), e(k-1)], inputs r, n."""
    K, n = Ad.shape[0], Ad.shape[1]
    N = n + 2
    g = kp + ki * T + kd / T                    # u = g e + ki I_prev - (kd / T) e_prev,  e = r - c x - n
    A = np.zeros((K, N, N))
    A[:, :n, :n] = Ad - g * np.einsum("ki,kj->kij", Bd, c)
    A[:, :n, n] = ki * Bd
    A[:, :n, n + 1] = -(kd / T) * Bd
    A[:, n, :n] = -T * c
    A[:, n, n] = 1.0
    A[:, n + 1, :n] = -c
    Br = np.zeros((K, N))
    Br[:, :n] = g * Bd
    Br[:, n] = T
    Br[:, n + 1] = 1.0
    Bn = -Br
    C = np.zeros((K, N))
    C[:, :n] = c
    Bdist = np.zeros((K, N))
    Bdist[:, :n] = Bd
    return A, Br, Bn, C, np.zeros(K), Bdist


def design_pid(tuning, T: float, inner: bool) -> LawDesign:
    """kp, ki, kd per axis group on the templates (see the module docstring)."""
    qft = tuning.qft
    groups = _groups(tuning, inner)
    n_iae = int(round(tuning.search.horizon / T))
    kps = np.geomspace(0.2, 20.0, 21)
    zetas = (0.7, 1.0, 1.4, 2.0, 2.8)
    ki_ratio = (0.0, 0.02, 0.05, 0.15)
    params, margins, iaes = {}, {}, {}
    count, met_all = 0, True
    for group, smp in groups.items():
        Ad, Bd, c = _plant(smp, T)
        k0 = _nominal_index(smp)
        n = Ad.shape[1]
        rows, systems = [], []
        for kp in kps:
            wn = math.sqrt(kp)                 # kp = wn^2, kd = 2 zeta wn on a unit double integrator
            for zeta in zetas:
                kd = 2 * zeta * wn
                for r in ki_ratio:
                    ki = r * kp * wn
                    count += 1
                    A, Br, Bn, C, Dn, Bdist = _pid_loop(Ad, Bd, c, T, kp, ki, kd)
                    t_r, s_r, pole = _check(A, Bn, C, Dn, qft, T, skip_state=n if ki == 0 else None)
                    ratio = max(t_r, s_r) if pole < 1.0 else math.inf
                    systems.append((A[k0], Br[k0], C[k0], Bdist[k0]) if ratio <= 1.0 else None)
                    rows.append((ratio, None, {"kp": float(kp), "ki": float(ki), "kd": float(kd)},
                                 {"T/W_s": t_r, "S/delta2": s_r, "max_pole": pole}))
        (ratio, iae, gains, m), met = _choose(_with_step_iaes(rows, systems, n_iae, T))
        if not math.isfinite(ratio):
            raise ValueError(f"no PID gains keep every template's closed loop stable (axes {group})")
        met_all = met_all and met
        for axis in group:
            params[axis] = dict(gains)
        margins[group] = m
        iaes[group] = iae
    return LawDesign("pid", params, margins, iaes, count, met_all)
