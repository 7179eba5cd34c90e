"""Constrained GPC: the cost (23)/(25) minimized each period as a QP under input and input-rate limits.

The unconstrained law of :mod:`companion.control.gpc` is the closed-form
minimizer (26)-(28).  A real airframe limits the channel input u, so here the
same cost

    J(U) = |G U + f - V|^2 + lambda |U|^2,   eq. (22)-(25),

with the free response f = F y(k) + H u0(k-1) and the softened reference V
of eq. (24), is minimized each period subject to

    u0_min <= u0(k+i) <= u0_max               i = 0 .. Nu-1   (input limits)
    |u0(k+i) - u0(k+i-1)| <= du_max           i = 0 .. Nu     (rate limit, optional)

with u0(k-1) the input of the last period and u0(k+Nu) = 0.  In the paper's
formulation the integrators are in A(z^-1) = (1 - z^-1)^2 (eq. (17)), so the
decision vector U of eq. (22) holds the inputs u0(k+i) themselves, not
increments: the input limit is a box on U and the rate limit a box on its
first differences (the increments du0(k+i) of Camacho & Bordons, Model
Predictive Control, 2nd ed., Section 7.2), u0(k+i) = u0(k-1) + du0(k) + ... +
du0(k+i).  In ADRC-GPC the limits of the real input u in [u_min, u_max]
become limits on u0 = b0 u + z3 (eq. (12)), with z3 the ESO's estimate of the
total disturbance, held over the horizon;
:class:`~companion.control.laws.ADRCGPCController` does that conversion each
period.

The rate limit includes the step from u0(k+Nu-1) to the zero input that the
prediction (22) assumes beyond the control horizon (G has Nu columns).
Without that terminal row the plan is inconsistent (it may accelerate at the
limit and "stop" at once after Nu periods) and a tight rate limit makes the
loop oscillate or diverge (measured: a 1 m step with |u| <= 5, du_max =
0.02, Nu = 20 diverges without it and settles with it).  The price: no more
than about Nu du_max of u0 is ever planned, so choose du_max >= (the u0 the
loop needs) / Nu.

If both limits are given and the rate limit cannot reach the input range in
one period (the range moved with z3 or with the caller's bounds), the input
limit wins: the first move goes to the nearest end of the range; likewise the
terminal row gives way when zero is out of the horizon's reach.  The QP is
therefore always feasible.

With no limit binding, the QP's minimizer is the unconstrained one and the
law gives eq. (28)'s input (to rounding).  Everything constant is computed
once (:func:`design_constrained_gpc`): the Hessian M = G^T G + lambda I and
its inverse (Nu is small), the gains that give the unconstrained minimizer
from y_r(k), the past outputs and the past inputs (from the Diophantine F and
H of eq. (20)), and the constraint products the active-set solver uses.  Per
period: the unconstrained minimizer, the bounds and, only when it violates a
limit, the solve.

Solvers:

* ``active-set`` (default): the dual active-set method of Goldfarb & Idnani,
  "A numerically stable dual method for solving strictly convex quadratic
  programs", Math. Programming 27 (1983).  It starts from the unconstrained
  minimizer, adds the most violated limit at each step and is exact (KKT
  conditions to rounding).  It is warm-started with the last period's active
  set, so while the same limits keep binding a period costs a few
  matrix-vector products.  Dense numpy; meant for small control horizons
  (Nu <= 20 or so).
* ``osqp``: OSQP (Stellato et al., Math. Programming Computation 12 (2020)),
  ADMM with solution polishing, warm-started; accurate to its tolerance.
  An optional dependency: ``pip install 'adrc-sitl[qp]'``.
"""
from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass

import numpy as np

from . import portable
from .gpc import GPCDesign, Preview, feedforward_gains, prediction_model, preview_gains
from .schema import ConfigError

__all__ = ["SOLVERS", "ConstrainedGPCDesign", "design_constrained_gpc", "ActiveSetQP", "OSQPQP",
           "ConstrainedGPCLaw", "require_osqp"]

SOLVERS = ("active-set", "osqp")
_INF = math.inf


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x in the machine-independent order (:func:`companion.control.portable.matvec`); empty when A has no column."""
    return portable.matvec(A, x) if A.shape[1] else np.zeros(A.shape[0])


def require_osqp(key: str = "solver") -> None:
    """Raise a one-line :class:`ConfigError` unless the optional ``osqp`` package is importable."""
    if importlib.util.find_spec("osqp") is None:
        raise ConfigError("", key, "value 'osqp' needs the osqp package, which is not installed; "
                                   "install the extra: pip install 'adrc-sitl[qp]'")


@dataclass(frozen=True, eq=False)
class ConstrainedGPCDesign:
    """The constant parts of the constrained GPC QP (see the module docstring).

    The gradient of J is -2 (c - M U) with c = G^T (V - f) of eq. (26), and
    the unconstrained minimizer M^-1 c is
    ``K_r y_r(k) - K_y [y(k), y(k-1), ...] - K_u [u0(k-1), ...]``;
    the first rows of K_r, K_y, K_u are P, Q(z^-1) and T(z^-1) - 1 of eq. (32)
    (the design's own values: the unconstrained move is eq. (28)'s to rounding,
    also for an ill-conditioned M such as the attitude loop's).
    Constraint rows ``C``: the identity (input limits on U), then, with a rate
    limit, the first-difference rows (row Nu is u0(k), its bound is taken
    around u0(k-1)) and the terminal row u0(k+Nu-1) (the step to the zero input
    the prediction (22) assumes beyond the control horizon).
    """

    gpc: GPCDesign
    du_max: float | None
    M: np.ndarray          # Hessian G^T G + lambda I of eq. (25)
    Minv: np.ndarray       # M^-1
    K_r: np.ndarray        # M^-1 G^T Fbar_alpha                 (Nu)
    K_y: np.ndarray        # M^-1 G^T (F - F_alpha e_1^T)       (Nu x len F_j)
    K_u: np.ndarray        # M^-1 G^T H                          (Nu x len H_j)
    C: np.ndarray          # constraint rows (Nu, or 2 Nu + 1 with a rate limit) x Nu
    W: np.ndarray          # M^-1 C^T
    S: np.ndarray          # C M^-1 C^T
    # With a reference known ahead (gpc.preview, no rate limit): the Nu moves' gains on r(k)..r(k+N) and on the
    # reference's input u_ff(k)..u_ff(k+N-1), row 0 the unconstrained design's (companion.control.gpc).
    preview_gains: np.ndarray | None = None        # Nu x (N + 1)
    feedforward_gains: np.ndarray | None = None    # Nu x N


def design_constrained_gpc(gpc: GPCDesign, du_max: float | None = None, A=None, B=None) -> ConstrainedGPCDesign:
    """Precompute the QP of ``gpc`` (designed for the double integrator, or for the given CARMA A, B)."""
    if du_max is not None and not (du_max > 0 and math.isfinite(du_max)):
        raise ValueError(f"du_max: value {du_max!r} out of range; allowed (0, inf) or None")
    N, Nu, lam, alpha = gpc.N, gpc.Nu, gpc.lam, gpc.alpha
    pm = prediction_model(gpc.T, N, Nu, A, B)
    G = pm.G
    M = portable.matmul(G.T, G) + lam * np.eye(Nu)
    Minv = portable.inv(M)   # the solve design_gpc uses for h: the same u0 to rounding
    Minv = (Minv + Minv.T) / 2
    if np.abs(portable.matvec(G, Minv[:, 0]) - gpc.h).max() > 1e-6 * np.abs(gpc.h).max():
        raise ValueError("the prediction model (A, B) differs from the one the GPC design was made for")
    a_j = portable.powers(alpha, np.arange(1, N + 1))
    F = pm.F.copy()
    F[:, 0] -= a_j                               # F - F_alpha: the y(k) terms of eq. (28)
    K = portable.solve(M, portable.matmul(G.T, np.column_stack([1 - a_j, F, pm.H])))
    K[0] = np.concatenate([[gpc.P], gpc.Q_poly, gpc.T_poly[1:]])
    nf = F.shape[1]
    C = np.eye(Nu)
    if du_max is not None:
        C = np.vstack([C, np.eye(Nu) - np.eye(Nu, k=-1), C[-1:]])
    W = portable.matmul(Minv, C.T)
    pre = ff = None
    if du_max is None and gpc.preview_gains is not None:
        pre, ff = _preview_rows(gpc, portable.solve(M, G.T), a_j)
    return ConstrainedGPCDesign(gpc=gpc, du_max=None if du_max is None else float(du_max), M=M,
                                Minv=Minv, K_r=K[:, 0], K_y=K[:, 1:1 + nf], K_u=K[:, 1 + nf:], C=C, W=W,
                                S=portable.matmul(C, W), preview_gains=pre, feedforward_gains=ff)


def _preview_rows(gpc: GPCDesign, KG: np.ndarray, a_j: np.ndarray):
    """Each move's previewed reference and reference-input gains (rows of M^-1 G^T, ``KG``): move i's
    unconstrained value is row i of M^-1 G^T (w - f - G_N U_ff) plus u_ff(k+i), so its gains are
    :func:`~companion.control.gpc.preview_gains` of that row, and :func:`~companion.control.gpc.feedforward_gains`
    with the unit moved to u_ff(k+i).  The limits then act on the moves themselves (the reference's input shifts
    the unconstrained minimizer, not the Hessian).  Without a rate limit only: its terminal row assumes zero input
    after the horizon, not the reference's."""
    pre = np.array([preview_gains(row, a_j) for row in KG])
    pre[0] = gpc.preview_gains
    if gpc.feedforward_gains is None:
        return pre, None
    ff = np.array([feedforward_gains(row, gpc.T) for row in KG])
    for i in range(1, ff.shape[0]):
        ff[i, 0] -= 1.0
        ff[i, i] += 1.0
    ff[0] = gpc.feedforward_gains
    return pre, ff


class ActiveSetQP:
    """Goldfarb-Idnani dual active-set method for min 1/2 x^T M x - c^T x subject to lo <= C x <= hi.

    ``solve(x0, c, lo, hi)`` takes the unconstrained minimizer x0 = M^-1 c (c
    itself is not needed) and returns the exact minimizer, or None if the
    limits are inconsistent.  After
    a solve, ``multipliers`` holds one multiplier per row of C with
    M x - c = C^T multipliers (>= 0 at an active lower bound, <= 0 at an active
    upper bound, 0 elsewhere).

    An active constraint is a row r and a side s (+1: lower bound, -1: upper),
    written s C_r x >= s b_r.  The inverse of the active rows' Schur matrix
    N^T M^-1 N (N: the signed active rows) is kept and updated by bordering as
    rows are added and dropped; since it does not depend on the bounds, the
    last period's active set and inverse start the next solve.
    """

    def __init__(self, qp: ConstrainedGPCDesign, tol: float = 1e-9):
        self.C, self.W, self.S = qp.C, qp.W, qp.S
        self.tol = float(tol)
        self.max_iter = 4 * qp.C.shape[0] + 10
        self.multipliers = np.zeros(qp.C.shape[0])
        self.reset()

    def reset(self) -> None:
        self._rows: list[int] = []
        self._signs: list[float] = []
        self._Sinv = np.zeros((0, 0))
        self._changed = False

    def _add(self, r: int, s: float, rv: np.ndarray, curv: float) -> None:
        n = len(self._rows)
        B = np.empty((n + 1, n + 1))
        B[:n, :n] = self._Sinv + np.outer(rv, rv) / curv
        B[:n, n] = B[n, :n] = -rv / curv
        B[n, n] = 1.0 / curv
        self._Sinv = B
        self._rows.append(r)
        self._signs.append(s)
        self._changed = True

    def _drop(self, k: int) -> None:
        B = self._Sinv
        col = np.delete(B[:, k], k)
        self._Sinv = np.delete(np.delete(B, k, 0), k, 1) - np.outer(col, col) / B[k, k]
        del self._rows[k], self._signs[k]
        self._changed = True

    def _on_active_set(self, x0, lo, hi):
        """Minimizer with the active constraints held as equalities, and their multipliers."""
        rows, s = self._rows, np.array(self._signs)
        bound = np.where(s > 0, lo[rows], hi[rows])
        mu = _mv(self._Sinv, s * (bound - _mv(self.C[rows], x0)))
        return x0 + _mv(self.W[:, rows], s * mu), mu

    def solve(self, x0, c, lo, hi):
        C, W, S = self.C, self.W, self.S
        self._changed = False
        for k in reversed(range(len(self._rows))):
            if not math.isfinite(lo[self._rows[k]] if self._signs[k] > 0 else hi[self._rows[k]]):
                self._drop(k)
        # Warm start: the last active set, less the constraints whose multipliers turn negative,
        # one at a time (what is left is a dual-feasible start, as the method needs).
        x, mu = x0, np.zeros(0)
        while self._rows:
            x, mu = self._on_active_set(x0, lo, hi)
            if mu.min() >= 0:
                break
            self._drop(int(np.argmin(mu)))
        else:
            x, mu = x0, np.zeros(0)
        for _ in range(self.max_iter):
            v = _mv(C, x)
            low, high = lo - v, v - hi
            viol = np.maximum(low, high)
            p = int(np.argmax(viol))
            if viol[p] <= self.tol:
                break
            sp = 1.0 if low[p] > high[p] else -1.0
            bp = lo[p] if sp > 0 else hi[p]
            mu_p = 0.0
            while True:   # add constraint p, dropping the blocking ones (Goldfarb & Idnani, step 2)
                rows, s = self._rows, np.array(self._signs)
                q = s * sp * S[rows, p]
                rv = _mv(self._Sinv, q)
                z = sp * W[:, p] - _mv(W[:, rows], s * rv)
                curv = S[p, p] - portable.dot(q, rv)
                t2 = sp * (bp - portable.dot(C[p], x)) / curv if curv > 1e-12 * S[p, p] else _INF
                block = np.flatnonzero(rv > 1e-12)
                ratios = mu[block] / rv[block]
                t1 = float(ratios.min()) if block.size else _INF
                t = min(t1, t2)
                if t == _INF:
                    return None
                if t2 < _INF:
                    x = x + t * z
                mu = mu - t * rv
                mu_p += t
                if t2 <= t1:
                    self._add(p, sp, rv, curv)
                    mu = np.append(mu, mu_p)
                    break
                k = int(block[np.argmin(ratios)])
                self._drop(k)
                mu = np.delete(mu, k)
        else:
            return None
        self.multipliers[:] = 0.0
        if self._rows:
            if self._changed:
                # Fresh inverse (no drift from the updates) and a polished x: active limits hold to rounding.
                rows, s = self._rows, np.array(self._signs)
                self._Sinv = portable.inv(S[np.ix_(rows, rows)] * np.outer(s, s))
                x, mu = self._on_active_set(x0, lo, hi)
            np.add.at(self.multipliers, self._rows, np.array(self._signs) * mu)
        return x


class OSQPQP:
    """The same QP solved by OSQP (warm-started ADMM with polishing); ``multipliers`` as for :class:`ActiveSetQP`."""

    def __init__(self, qp: ConstrainedGPCDesign, eps: float = 1e-9):
        require_osqp()
        import osqp
        from scipy import sparse

        m, n = qp.C.shape
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(qp.M, format="csc"), np.zeros(n), sparse.csc_matrix(qp.C),
                           np.full(m, -_INF), np.full(m, _INF), verbose=False, eps_abs=eps, eps_rel=eps,
                           polishing=True, warm_starting=True, max_iter=20000)
        self._ok = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        self.multipliers = np.zeros(m)

    def reset(self) -> None:
        return None

    def solve(self, x0, c, lo, hi):
        self._solver.update(q=-c, l=lo, u=hi)
        res = self._solver.solve(raise_error=False)
        if res.info.status_val not in self._ok:
            return None
        self.multipliers[:] = -res.y   # OSQP: M x + q + C^T y = 0
        return res.x


class ConstrainedGPCLaw:
    """GPC under input limits u0 in [lo, hi] (given per period) and |du0| <= du_max: the cost (25) as a QP.

    ``step(reference, measurement, lo=None, hi=None) -> u0`` (None: that side
    unbounded); ``applied(u0)`` and ``reset(y0, u0)`` as for
    :class:`~companion.control.gpc.GPCLaw`.  ``bound`` tells whether a limit
    changed the input in the last period.  ``tol``: a limit violated by the
    unconstrained minimizer by no more than this (u0 units) starts no solve.
    If a solve fails (it should not: the bounds are made consistent first),
    the unconstrained input, limited, is used and ``failures`` counts it.
    """

    def __init__(self, qp: ConstrainedGPCDesign, solver: str = "active-set", tol: float = 1e-9):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        self.qp = qp
        self.design = qp.gpc
        self.tol = float(tol)   # limit violation (in u0 units) below which no solve is made
        self.solver = ActiveSetQP(qp, tol) if solver == "active-set" else OSQPQP(qp)
        Nu = qp.gpc.Nu
        self._du = qp.du_max
        self._yv = np.zeros(qp.K_y.shape[1])   # y(k), y(k-1), ...
        self._uv = np.zeros(qp.K_u.shape[1])   # u0(k-1), u0(k-2), ...
        self._lo = np.full(qp.C.shape[0], -_INF)
        self._hi = np.full(qp.C.shape[0], _INF)
        if self._du is not None:
            self._lo[Nu + 1:2 * Nu] = -self._du
            self._hi[Nu + 1:2 * Nu] = self._du
        self.bound = False
        self.failures = 0
        # One move and input limits only: the QP is one variable in a box, its minimizer the clipped move; the
        # same sums in the same order as the general path (matvec's sequential sums), as floats.
        self._box1 = Nu == 1 and self._du is None and solver == "active-set"
        self._k1 = (float(qp.K_r[0]), qp.K_y[0].tolist(), qp.K_u[0].tolist())

    def reset(self, y0: float = 0.0, u0: float = 0.0) -> None:
        self._yv[:] = y0
        self._uv[:] = u0
        self.solver.reset()
        self.bound = False

    def step(self, reference, measurement: float, lo: float | None = None, hi: float | None = None) -> float:
        """``reference``: r(k) (held over the horizon) or a :class:`~companion.control.gpc.Preview` whose ``term``
        holds each move's previewed term (Nu values, :attr:`ConstrainedGPCDesign.preview_gains`)."""
        qp, yv, uv = self.qp, self._yv, self._uv
        yv[1:] = yv[:-1]
        yv[0] = measurement
        if self._box1:
            return self._step_box1(reference, lo, hi)
        if type(reference) is Preview:       # the moves' previewed terms (ConstrainedGPCDesign.preview_gains)
            x = np.asarray(reference.term, float) - _mv(qp.K_y, yv) - _mv(qp.K_u, uv)
        else:
            x = qp.K_r * reference - _mv(qp.K_y, yv) - _mv(qp.K_u, uv)    # eq. (26): the unconstrained minimizer
        u0 = free = float(x[0])
        if lo is not None or hi is not None or self._du is not None:
            first_lo, first_hi = self._set_bounds(lo, hi)
            v = _mv(qp.C, x)
            if (v < self._lo - self.tol).any() or (v > self._hi + self.tol).any():
                xs = self.solver.solve(x, _mv(qp.M, x), self._lo, self._hi)
                if xs is None:
                    self.failures += 1
                else:
                    u0 = float(xs[0])
            u0 = min(max(u0, first_lo), first_hi)   # exact limits (OSQP meets them to its tolerance)
        self.bound = u0 != free
        uv[1:] = uv[:-1]
        uv[0] = u0
        return u0

    def _step_box1(self, reference, lo, hi) -> float:
        """:meth:`step` for one move under input limits only (Nu 1, no rate limit): the move clipped to them."""
        kr, ky, ku = self._k1
        yv, uv = self._yv, self._uv
        x = float(reference.term[0]) if type(reference) is Preview else kr * reference
        if ky:
            acc = ky[0] * float(yv[0])
            for k, y in zip(ky[1:], yv[1:].tolist()):
                acc += k * y
            x -= acc
        if ku:
            acc = ku[0] * float(uv[0])
            for k, u in zip(ku[1:], uv[1:].tolist()):
                acc += k * u
            x -= acc
        u0 = x
        if lo is not None or hi is not None:
            a = -_INF if lo is None else float(lo)
            b = _INF if hi is None else float(hi)
            if a > b:
                raise ValueError(f"input bounds are inverted: lo {a!r} > hi {b!r}")
            u0 = min(max(x, a), b)
        self.bound = u0 != x
        uv[1:] = uv[:-1]
        uv[0] = u0
        return u0

    def _set_bounds(self, lo, hi) -> tuple[float, float]:
        """Fill the per-period bound vectors; return the interval allowed for the first move u0(k)."""
        Nu = self.design.Nu
        a = -_INF if lo is None else float(lo)
        b = _INF if hi is None else float(hi)
        if a > b:
            raise ValueError(f"input bounds are inverted: lo {a!r} > hi {b!r}")
        self._lo[:Nu] = a
        self._hi[:Nu] = b
        if self._du is None:
            return a, b
        du = self._du
        # Input limits win over the rate limit when the range is out of one period's reach,
        # and both over the terminal row when zero input is out of the horizon's reach.
        prev = min(max(float(self._uv[0]), a - du), b + du)
        self._lo[Nu], self._hi[Nu] = prev - du, prev + du
        self._lo[-1] = min(-du, b, prev + Nu * du)
        self._hi[-1] = max(du, a, prev - Nu * du)
        return max(a, prev - du), min(b, prev + du)

    def applied(self, u0: float) -> None:
        """Replace the last u0 in the history (used when the channel input was limited)."""
        self._uv[0] = float(u0)
