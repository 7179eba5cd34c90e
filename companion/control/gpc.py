"""Generalized predictive control of the ESO-compensated channel, eq. (13)-(28) and (32)-(34).

After ESO compensation, eq. (12)-(13), every channel is the double integrator
y'' = u0.  Its ZOH model, eq. (16)-(17), is the CARMA model

    A(z^-1) y(k) = B(z^-1) u0(k-1),  A = (1 - z^-1)^2,  B = T^2/2 (1 + z^-1).

Design (done once, :func:`design_gpc`):

* the Diophantine equations (18) are solved for j = 1..N, either for any A, B
  by polynomial division (:func:`solve_diophantine`) or, for the double
  integrator, in the closed form of eq. (20) (:func:`double_integrator_diophantine`);
  the two agree (tested);
* G (N x Nu, lower-triangular Toeplitz of g_1..g_N), F and H of eq. (22);
* the gain row h^T = [1 0 ... 0](G^T G + lambda I)^-1 G^T of eq. (27)-(28);
* the equivalent polynomials of eq. (32): T(z^-1) = 1 + z^-1 h^T H(z^-1),
  P = h^T Fbar_alpha, Q(z^-1) = h^T (F(z^-1) - F_alpha), and the 2-DOF pair of
  eq. (34): controller C = Q / T, prefilter F_p = P / Q.

Runtime (:class:`GPCLaw`, O(1) per step): eq. (28) is exactly the difference
equation T(z^-1) u0(k) = P y_r(k) - Q(z^-1) y(k).  With the reference known
ahead (:class:`Preview`, ``gpc.preview``), P y_r(k) becomes
sum_i c_i r(k+i) + sum_i f_i u_ff(k+i): the cost (23) on the future reference,
each w(k+j) = r(k+j) - alpha^j (r(k) - y(k)) (eq. (24)'s softening of the error,
the same w for a held reference; :func:`preview_gains`), and the input counted
from u_ff, the one that moves the model of eq. (17) along the reference (its
acceleration, :func:`reference_input`), so that the Nu moves and the zero input
after them are the deviation from it (:func:`feedforward_gains`).  The rest of
the law is unchanged; a held reference gives the plain law.

The prediction matrices G, F, H of eq. (22) are also available on their own
(:func:`prediction_model`), for the constrained law of
:mod:`companion.control.constrained`, which solves the cost (25) as a QP.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import portable

__all__ = [
    "Diophantine", "solve_diophantine", "double_integrator_diophantine", "double_integrator_model",
    "PredictionModel", "prediction_model", "GPCDesign", "design_gpc", "GPCLaw", "Preview", "preview_gains",
    "feedforward_gains", "reference_input", "reference_input_gains",
]


@dataclass(frozen=True)
class Diophantine:
    """Solutions of eq. (18) for j = 1..N.

    ``E[j-1]``, ``F[j-1]``, ``H[j-1]`` are coefficient arrays in powers of z^-1;
    ``g`` holds g_1..g_N (G_j = g_1 + ... + g_j z^-(j-1), the step-response
    coefficients, identical for every j).
    """

    E: tuple
    F: tuple
    H: tuple
    g: np.ndarray


def _poly_mul(a, b):
    """The product of two polynomials, each coefficient summed in a fixed order (companion.control.portable)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = np.zeros(a.size + b.size - 1)
    for i in range(a.size):
        out[i:i + b.size] += a[i] * b
    return out


def solve_diophantine(A, B, N: int) -> Diophantine:
    """Solve 1 = E_j A + z^-j F_j and E_j B = G_j + z^-j H_j for j = 1..N, for any monic A and any B."""
    A = np.atleast_1d(np.asarray(A, float))
    B = np.atleast_1d(np.asarray(B, float))
    if A.size == 0 or A[0] != 1.0:
        raise ValueError("A(z^-1) must be monic (A[0] == 1)")
    if N < 1:
        raise ValueError(f"N must be >= 1, got {N}")
    na = A.size - 1
    # E_j is the first j terms of the power series of 1/A.
    series = np.zeros(N)
    for n in range(N):
        acc = 1.0 if n == 0 else 0.0
        for i in range(1, min(n, na) + 1):
            acc -= A[i] * series[n - i]
        series[n] = acc
    E, F, H = [], [], []
    g = None
    for j in range(1, N + 1):
        Ej = series[:j].copy()
        rem = -_poly_mul(Ej, A)
        rem[0] += 1.0  # 1 - E_j A, whose first j coefficients vanish
        Fj = np.zeros(max(na, 1))
        tail = rem[j:]
        Fj[: tail.size] = tail
        EB = _poly_mul(Ej, B)
        Gj = EB[:j]
        Hj = EB[j:] if EB.size > j else np.zeros(1)
        E.append(Ej)
        F.append(Fj)
        H.append(Hj.copy())
        g = Gj
    return Diophantine(E=tuple(E), F=tuple(F), H=tuple(H), g=np.asarray(g, float))


def double_integrator_model(T: float):
    """A(z^-1), B(z^-1) of eq. (17) for sample time T."""
    return np.array([1.0, -2.0, 1.0]), T * T / 2 * np.array([1.0, 1.0])


def double_integrator_diophantine(T: float, N: int) -> Diophantine:
    """The closed form of eq. (20): e_j = j, F_j = (j+1) - j z^-1, g_j = T^2/2 (2j-1), H_j = j T^2/2."""
    c = T * T / 2
    E = tuple(np.arange(1, j + 1, dtype=float) for j in range(1, N + 1))
    F = tuple(np.array([j + 1.0, -float(j)]) for j in range(1, N + 1))
    H = tuple(np.array([j * c]) for j in range(1, N + 1))
    g = c * (2 * np.arange(1, N + 1) - 1.0)
    return Diophantine(E=E, F=F, H=H, g=g)


@dataclass(frozen=True, eq=False)
class PredictionModel:
    """The matrices of eq. (22): Y = G U + F y(k) + H u0(k-1).

    ``G`` is N x Nu (lower-triangular Toeplitz of g_1..g_N); row j-1 of ``F``
    holds the coefficients of F_j(z^-1), applied to y(k), y(k-1), ...; row
    j-1 of ``H`` those of H_j(z^-1), applied to u0(k-1), u0(k-2), ...
    """

    G: np.ndarray
    F: np.ndarray
    H: np.ndarray


def _stack(rows) -> np.ndarray:
    out = np.zeros((len(rows), max(r.size for r in rows)))
    for i, r in enumerate(rows):
        out[i, : r.size] = r
    return out


def prediction_model(T: float, N: int, Nu: int, A=None, B=None) -> PredictionModel:
    """G, F, H of eq. (22) from the Diophantine solutions (20) (double integrator) or (18) (any A, B)."""
    if A is None and B is None:
        dio = double_integrator_diophantine(T, N)
    else:
        if A is None or B is None:
            raise ValueError("give both A and B, or neither")
        dio = solve_diophantine(A, B, N)
    g = dio.g
    G = np.zeros((N, Nu))
    for i in range(Nu):
        G[i:, i] = g[: N - i]
    return PredictionModel(G=G, F=_stack(dio.F), H=_stack(dio.H))


@dataclass(frozen=True)
class GPCDesign:
    """A designed GPC law and its equivalent polynomials (all coefficient tuples in powers of z^-1)."""

    T: float
    N: int
    Nu: int
    lam: float
    alpha: float
    h: np.ndarray          # gain row of eq. (28), length N
    T_poly: tuple          # T(z^-1), T_poly[0] == 1
    P: float               # P(z^-1) (a constant)
    Q_poly: tuple          # Q(z^-1)
    preview_gains: np.ndarray | None = None   # c_0..c_N of the previewed reference term sum_i c_i r(k+i) (sum: P)
    feedforward_gains: np.ndarray | None = None   # f_0..f_(N-1) of the reference's input term sum_i f_i u_ff(k+i)

    @property
    def C(self) -> tuple[tuple, tuple]:
        """Feedback controller C(z^-1) = Q / T of eq. (34) as (num, den)."""
        return tuple(self.Q_poly), tuple(self.T_poly)

    @property
    def Fp(self) -> tuple[tuple, tuple]:
        """Prefilter F_p(z^-1) = P / Q of eq. (34), normalized so den[0] == 1."""
        q0 = self.Q_poly[0]
        return (self.P / q0,), tuple(q / q0 for q in self.Q_poly)

    def C_factored(self) -> tuple[float, float, float]:
        """(gain, zero, pole) with C = gain (1 - zero z^-1) / (1 + pole z^-1), the form of eq. (43)."""
        q = self.Q_poly
        t = self.T_poly
        return q[0], -q[1] / q[0] if len(q) > 1 else 0.0, t[1] if len(t) > 1 else 0.0


def design_gpc(T: float, N: int, Nu: int, lam: float, alpha: float, A=None, B=None) -> GPCDesign:
    """Design GPC for the double integrator of eq. (17) (or any CARMA A, B given explicitly).

    Raises ``ValueError`` naming the parameter when a value is outside its range:
    T > 0, N >= 1, 1 <= Nu <= N, lam > 0, 0 <= alpha < 1.
    """
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"T: value {T!r} out of range; allowed (0, inf)")
    if int(N) != N or N < 1:
        raise ValueError(f"N: value {N!r} out of range; allowed integer >= 1")
    if int(Nu) != Nu or not (1 <= Nu <= N):
        raise ValueError(f"Nu: value {Nu!r} out of range; allowed integer in [1, N={N}]")
    if not (lam > 0 and math.isfinite(lam)):
        raise ValueError(f"lam: value {lam!r} out of range; allowed (0, inf)")
    if not (0 <= alpha < 1):
        raise ValueError(f"alpha: value {alpha!r} out of range; allowed [0, 1)")
    N, Nu = int(N), int(Nu)
    pm = prediction_model(T, N, Nu, A, B)
    G, Fm, Hm = pm.G, pm.F, pm.H
    # Every product and the solve in a fixed order (companion.control.portable): the design is the same
    # to the last bit on every machine, whatever BLAS kernel or thread count numpy's BLAS would pick.
    M = portable.matmul(G.T, G) + lam * np.eye(Nu)
    # First row of M^-1 G^T: solve M^T x = e1 (M symmetric), then h = G x.
    e1 = np.zeros(Nu)
    e1[0] = 1.0
    x = portable.solve(M, e1)
    h = portable.matvec(G, x)
    a_j = portable.powers(alpha, np.arange(1, N + 1))
    P = portable.dot(h, 1 - a_j)
    Q = np.array([portable.dot(h, col) for col in Fm.T])
    Q[0] -= portable.dot(h, a_j)
    Tp = np.concatenate([[1.0], [portable.dot(h, col) for col in Hm.T]])
    return GPCDesign(T=float(T), N=N, Nu=Nu, lam=float(lam), alpha=float(alpha), h=h,
                     T_poly=tuple(float(v) for v in Tp), P=P, Q_poly=tuple(float(v) for v in Q),
                     preview_gains=preview_gains(h, a_j),
                     feedforward_gains=feedforward_gains(h, T) if A is None and B is None and N >= 3 else None)


def preview_gains(h, alpha_j) -> np.ndarray:
    """The gains c_0..c_N of the reference term sum_i c_i r(k+i) of eq. (28) with a known future reference.

    ``h``: the gain row of eq. (28); ``alpha_j``: alpha^j, j = 1..N.  The cost (23) tracks
    w(k+j) = r(k+j) - alpha^j (r(k) - y(k)) (eq. (24)'s softening applied to the error: for a held r the same
    w as eq. (24)), so h^T w gives c_j = h_j and c_0 = -h^T alpha^j (the y(k) part is Q's, unchanged), and
    sum_i c_i = P: a held reference gives the plain law."""
    h = np.asarray(h, float)
    c = np.zeros(h.size + 1)
    c[1:] = h
    c[0] = -portable.dot(h, alpha_j)
    return c


def feedforward_gains(h, T: float) -> np.ndarray:
    """The gains f_0..f_(N-1) of the reference's input in eq. (28), sum_i f_i u_ff(k+i), with a known future reference.

    The input is counted from the reference's own, u0 = u_ff + u~: ``u_ff(k+i)`` moves the model along r
    (:func:`reference_input`), and the Nu moves of eq. (27) and the zero input after them are u~'s.  The
    prediction gains G_N u_ff (G_N the N x N Toeplitz of the impulse response g), so u0(k) = u_ff(k) +
    h^T (w - f) - (G_N^T h)^T U_ff: f = e_1 - G_N^T h.  With eq. (20)'s g_m = T^2/2 (2m - 1) the product is
    (G_N^T h)_i = T^2/2 (sum_{j>=i} (2j + 1) h_j - 2 i sum_{j>=i} h_j) (0-based), two suffix sums: O(N), not the
    N x N product (np.cumsum: a strictly sequential sum, machine-independent as companion.control.portable's)."""
    h = np.asarray(h, float)
    j = np.arange(h.size, dtype=float)
    s0 = np.cumsum(h[::-1])[::-1]
    s1 = np.cumsum((h * (2.0 * j + 1.0))[::-1])[::-1]
    f = -(T * T / 2.0) * (s1 - 2.0 * j * s0)
    f[0] += 1.0
    return f


_FIRST = (1.5, -3.5, 2.5, -0.5)     # T^2 u_ff(k) on r(k)..r(k+3)
_MID = (0.5, -0.5, -0.5, 0.5)       # T^2 u_ff(k+i) on r(k+i-1)..r(k+i+2)
_LAST = (-0.5, 2.5, -3.5, 1.5)      # T^2 u_ff(k+N-1) on r(k+N-3)..r(k+N)


def reference_input(window, T: float, out=None) -> np.ndarray:
    """u_ff(k+i), i = 0..N-1, of the double integrator of eq. (17) along a reference ``window`` r(k)..r(k+N)
    (rows: channels, shape (m, N+1), N >= 3): the acceleration at the middle of each period, where a ZOH input
    acts, the second derivative of the cubic through r(k+i-1)..r(k+i+2) (at the ends, through the first or the
    last four samples); exact on a cubic.  Into ``out`` (m, N) if given.  Element by element, in a fixed order."""
    r = np.asarray(window, float)
    n = r.shape[1] - 1
    if n < 3:
        raise ValueError(f"a reference input needs N >= 3 periods, got {n}")
    u = np.empty((r.shape[0], n)) if out is None else out
    mid = u[:, 1:n - 1]                 # _MID's taps, one array operation each
    np.subtract(r[:, 0:n - 2], r[:, 1:n - 1], out=mid)
    mid += r[:, 3:n + 1]
    mid -= r[:, 2:n]
    mid *= 0.5
    u[:, 0] = portable.matvec_rows(r[:, :4].tolist(), _FIRST)
    u[:, n - 1] = portable.matvec_rows(r[:, n - 3:].tolist(), _LAST)
    u *= 1.0 / (T * T)
    return u


def reference_input_gains(f, T: float) -> np.ndarray:
    """The gains on r(k)..r(k+N) of sum_i f_i u_ff(k+i) with u_ff of :func:`reference_input` (its transpose
    applied to ``f``): the previewed law as one linear map of the window where no bound acts on u_ff.  In a fixed
    order."""
    f = [float(v) for v in f]
    n = len(f)
    e = [0.0] * (n + 1)
    for i, fi in enumerate(f):
        if i == 0:
            first, taps = 0, _FIRST
        elif i == n - 1:
            first, taps = n - 3, _LAST
        else:
            first, taps = i - 1, _MID
        for j, tap in enumerate(taps):
            e[first + j] += fi * tap
    return np.array(e) / (T * T)


class Preview(NamedTuple):
    """A reference known ahead, as a channel law takes it: r(k) now and sum_i c_i r(k+i) + sum_i f_i u_ff(k+i)
    (:func:`preview_gains`; made by the loop, which holds the whole window).  For the constrained law
    (:mod:`companion.control.constrained`) ``term`` holds that sum for each of its Nu moves."""

    now: float
    term: float


class GPCLaw:
    """Runtime GPC law, eq. (28) as T(z^-1) u0(k) = P y_r(k) - Q(z^-1) y(k).  O(deg) per step."""

    __slots__ = ("design", "_P", "_q", "_t", "_y", "_u")

    def __init__(self, design: GPCDesign):
        self.design = design
        self._P = design.P
        self._q = tuple(design.Q_poly)
        self._t = tuple(design.T_poly[1:])
        self._y = [0.0] * (len(self._q) - 1)   # y(k-1), y(k-2), ...
        self._u = [0.0] * len(self._t)         # u0(k-1), u0(k-2), ...

    def reset(self, y0: float = 0.0, u0: float = 0.0) -> None:
        """Start from rest at output y0: the past outputs equal y0, the past inputs u0."""
        self._y = [float(y0)] * len(self._y)
        self._u = [float(u0)] * len(self._u)

    def step(self, reference, measurement: float) -> float:
        """``reference``: r(k) (held over the horizon, eq. (24)) or a :class:`Preview` of the future one."""
        q, t, yh, uh = self._q, self._t, self._y, self._u
        ref = reference.term if type(reference) is Preview else self._P * reference
        if len(yh) == 1 and len(uh) == 1:
            # The double integrator of eq. (17): Q and T are first order.
            u = ref - q[0] * measurement - q[1] * yh[0] - t[0] * uh[0]
            yh[0] = measurement
            uh[0] = u
            return u
        u = ref - q[0] * measurement
        for i in range(len(yh)):
            u -= q[i + 1] * yh[i]
        for i in range(len(uh)):
            u -= t[i] * uh[i]
        if yh:
            yh.insert(0, measurement)
            yh.pop()
        if uh:
            uh.insert(0, u)
            uh.pop()
        return u

    def applied(self, u0: float) -> None:
        """Replace the last u0 in the history (used when the channel input was limited)."""
        if self._u:
            self._u[0] = float(u0)
