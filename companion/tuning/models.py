"""The two-degree-of-freedom equivalent model of ADRC-GPC, eq. (29)-(35), and its exact sampled twin.

Channel plant, eq. (30) (with the input gain b the paper takes equal to the
ESO's b0):  G(s) = b / (s^2 + a s).

Continuous ESO, eq. (9), (11), (29), with u = (u0 - z3) / b0, eq. (12).
Writing E(s) = (s + wo)^3, Q2(s) = s^2 + 3 wo s + 3 wo^2 and r = b0 / b, the
loop algebra gives

    y = E / (s^2 D) u0 - wo^3 / D n,   D(s) = r (s + a) Q2(s) + wo^3,

so that (r = 1)  D(s) = s^3 + (3wo + a) s^2 + (3wo^2 + 3a wo) s + wo^3 + 3a wo^2:

* G_eq = E / (s^2 D) = G_p G_0, eq. (31) and (34) -- confirmed;
* G_p = E / D, G_0 = 1 / s^2, eq. (34) -- confirmed;
* measurement noise n -> output y: -wo^3 / D(s).  Eq. (35) prints
  Gn = wo^2 s / (s^3 + (2wo + a) s^2 + (wo^2 + 2a wo) s + 2a wo^2) instead,
  whose poles are not poles of this loop; at a = 0 it is wo^2 / (s + wo)^2,
  the noise path of a *second*-order observer, where the third-order ESO of
  eq. (9) gives wo^3 / (s + wo)^3.  Both are provided
  (:func:`Gn`, ``model="eq35"`` or ``"eso-structure"``); the criterion
  defaults to the printed one, which reproduces the paper's interval.

Discrete parts, evaluated at z = exp(j w T): the GPC controller
C(z^-1) = Q / T and prefilter F_p(z^-1) = P / Q of eq. (34) (coefficients in
powers of z^-1; see :mod:`companion.control.gpc`).  F_p has no z^-1 in its
numerator: eq. (33) gives y = F_p C G_d / (1 + C G_d) y_r with F_p = P / Q
exactly; the z^-1 printed in eq. (48) would delay the reference by one
sample (tested).

The *sampled* model is the loop the runner actually flies: the plant sampled
with a zero-order hold, the discrete ESO of :mod:`companion.control.eso`
(current observer, y(k) and u(k-1)), u(k) = (u0(k) - z3(k)) / b0.  Its
u0 -> y response, :func:`Geq_sampled`, replaces G_eq when
``qft.model: sampled``; :func:`closed_loop` builds the whole linear loop
(8 states) for step responses and pole checks.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.signal

from companion.control.eso import design_eso
from companion.control.gpc import GPCDesign

__all__ = [
    "plant_G", "Gp", "G0", "Geq", "Gn", "geq_polynomials", "eval_zinv", "C_response", "Fp_response",
    "zoh_plant", "inner_zoh_plant", "eso_matrices", "Geq_sampled", "closed_loop", "closed_loop_poles", "step_phi",
    "step_closed_loop", "geq_zoh", "sampled_geq_tf", "phi_polynomials", "batched_step", "step_iae",
    "step_iae_predictor",
    "sampled_open_loop", "sampled_response", "siso_response", "Geq_estimate", "FEEDBACKS", "OUTPUTS",
]


def _s(w):
    return 1j * np.asarray(w, float)


def _b(w, x):
    """Broadcast plant parameters (K,) against frequencies (F,) -> (F, K) when both are arrays."""
    w = np.asarray(w, float)
    x = np.asarray(x, float)
    if w.ndim == 1 and x.ndim == 1:
        return w[:, None], x[None, :]
    return w, x


def plant_G(w, a, b=1.0):
    """Eq. (30): G(jw) = b / ((jw)^2 + a jw)."""
    w, a = _b(w, a)
    s = _s(w)
    return np.asarray(b) / (s * s + a * s)


def _D(s, wo, a, r):
    return r * (s + a) * (s * s + 3 * wo * s + 3 * wo * wo) + wo ** 3


def Gp(w, omega_o, a, b=1.0, b0=1.0):
    """Eq. (34): G_p(jw) = (s + wo)^3 / D(s) (the ESO's deviation from the ideal 1/s^2)."""
    w, wo = _b(w, omega_o)
    s = _s(w)
    a = np.asarray(a, float)
    r = b0 / np.asarray(b, float)
    return (s + wo) ** 3 / _D(s, wo, a, r)


def G0(w):
    """Eq. (34): G_0(jw) = 1 / (jw)^2."""
    s = _s(w)
    return 1.0 / (s * s)


def Geq(w, omega_o, a, b=1.0, b0=1.0):
    """Eq. (31): G_eq(jw) = G_p G_0, the plant seen by the GPC law (u0 -> y)."""
    w2, wo = _b(w, omega_o)
    s = _s(w2)
    a = np.asarray(a, float)
    r = b0 / np.asarray(b, float)
    return (s + wo) ** 3 / (s * s * _D(s, wo, a, r))


def Gn(w, omega_o, a, model: str = "eq35", b=1.0, b0=1.0):
    """Measurement noise -> output: eq. (35) as printed (``eq35``) or derived from eq. (9) (``eso-structure``)."""
    w2, wo = _b(w, omega_o)
    s = _s(w2)
    a = np.asarray(a, float)
    if model == "eq35":
        return wo * wo * s / (s ** 3 + (2 * wo + a) * s * s + (wo * wo + 2 * a * wo) * s + 2 * a * wo * wo)
    if model == "eso-structure":
        r = b0 / np.asarray(b, float)
        return -wo ** 3 / _D(s, wo, a, r)
    raise ValueError(f"unknown noise model {model!r}; allowed: eq35, eso-structure")


def geq_polynomials(omega_o: float, a: float, b: float = 1.0, b0: float = 1.0):
    """(num, den) of G_eq(s) in descending powers of s (eq. (31))."""
    wo = float(omega_o)
    r = b0 / b
    E = np.poly([-wo, -wo, -wo])
    D = np.polyadd(r * np.polymul([1.0, a], [1.0, 3 * wo, 3 * wo * wo]), [wo ** 3])
    return E, np.polymul([1.0, 0.0, 0.0], D)


def eval_zinv(coeffs, w, T: float):
    """A polynomial in powers of z^-1 (coeffs[0] + coeffs[1] z^-1 + ...) at z = exp(j w T)."""
    zi = np.exp(-1j * np.asarray(w, float) * T)
    return np.polyval(np.asarray(coeffs, float)[::-1], zi)


def C_response(design: GPCDesign, w):
    """C(e^{jwT}) = Q / T, eq. (34)."""
    num, den = design.C
    return eval_zinv(num, w, design.T) / eval_zinv(den, w, design.T)


def Fp_response(design: GPCDesign, w):
    """F_p(e^{jwT}) = P / Q, eq. (34) (no extra z^-1, see the module docstring)."""
    num, den = design.Fp
    return eval_zinv(num, w, design.T) / eval_zinv(den, w, design.T)


# --------------------------------------------------------------------------------------------------
# Sampled (exact discrete) loop


def zoh_plant(a, b, T: float):
    """ZOH samples of G(s) = b / (s^2 + a s): x = [y, y'], x(k+1) = Ad x(k) + Bd u(k), batched over a.

    Closed form, e = exp(-aT):  Ad = [[1, (1-e)/a], [0, e]],  Bd = b [(T - (1-e)/a)/a, (1-e)/a]
    (series in aT for small aT, where the closed form cancels).  Returns Ad (K, 2, 2), Bd (K, 2).
    """
    a = np.atleast_1d(np.asarray(a, float))
    b = np.broadcast_to(np.asarray(b, float), a.shape)
    x = a * T
    small = np.abs(x) < 1e-3
    safe = np.where(small, 1.0, a)
    phi1 = np.where(small, T * (1 - x / 2 + x * x / 6 - x ** 3 / 24), -np.expm1(-x) / safe)
    phi2 = np.where(small, T * T * (0.5 - x / 6 + x * x / 24 - x ** 3 / 120), (T - phi1) / safe)
    Ad = np.zeros((a.size, 2, 2))
    Ad[:, 0, 0] = 1.0
    Ad[:, 0, 1] = phi1
    Ad[:, 1, 1] = np.exp(-x)
    Bd = np.stack([b * phi2, b * phi1], axis=1)
    return Ad, Bd


def eso_matrices(omega_o, b0: float, T: float, discretization: str = "zoh-current"):
    """Phi (K, 3, 3), Gamma (K, 3), L (K, 3) of the discrete ESO for each omega_o."""
    wos = np.atleast_1d(np.asarray(omega_o, float))
    designs = [design_eso(float(wo), b0, T, discretization) for wo in wos]
    return (np.array([d.Phi for d in designs]), np.array([d.Gamma for d in designs]),
            np.array([d.L for d in designs]))


FEEDBACKS = ("measurement", "estimate")
OUTPUTS = ("y", "z1", "u")


_INNER_PLANTS: dict = {}      # the last designs' sampled plants (a design tries many laws on one plant set)


def inner_zoh_plant(a, b, inner, T: float):
    """ZOH samples of G(s) = b H(s) / (s^2 + a s), H(s) = num / den the inner loop's response (one per plant),
    batched: Ad (K, n, n), Bd (K, n), c (K, n) (y = c x), the plants of lower order padded with states that
    neither move nor show (eigenvalue 0, unobservable).  Memoized on every input (read-only arrays): the
    sampling (an expm per plant) is the same for every law and observer a design tries on the set."""
    a = np.atleast_1d(np.asarray(a, float))
    b = np.broadcast_to(np.asarray(b, float), a.shape)
    key = (a.tobytes(), np.ascontiguousarray(b).tobytes(), float(T),
           tuple((tuple(np.asarray(num, float).ravel()), tuple(np.asarray(den, float).ravel())) for num, den in inner))
    hit = _INNER_PLANTS.get(key)
    if hit is None:
        if len(_INNER_PLANTS) >= 16:
            _INNER_PLANTS.clear()
        hit = _INNER_PLANTS[key] = _inner_zoh_plant(a, b, inner, T)
    return hit


def _inner_zoh_plant(a, b, inner, T: float):
    sys = []
    for ak, bk, (num, den) in zip(a, b, inner):
        A, B, C, _ = scipy.signal.tf2ss(bk * np.asarray(num, float), np.polymul([1.0, ak, 0.0], den))
        n = A.shape[0]
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A * T
        M[:n, n] = B[:, 0] * T
        E = scipy.linalg.expm(M)
        sys.append((E[:n, :n], E[:n, n], C[0]))
    n = max(x[0].shape[0] for x in sys)
    Ad = np.zeros((a.size, n, n))
    Bd = np.zeros((a.size, n))
    c = np.zeros((a.size, n))
    for k, (Ak, Bk, ck) in enumerate(sys):
        m = Ak.shape[0]
        Ad[k, :m, :m] = Ak
        Bd[k, :m] = Bk
        c[k, :m] = ck
    for arr in (Ad, Bd, c):
        arr.setflags(write=False)
    return Ad, Bd, c


def sampled_open_loop(a, b, omega_o, b0: float, T: float, discretization: str = "zoh-current", inner=None):
    """The sampled plant + discrete ESO + eq. (12) with the GPC loop open, batched over plants.

    State at step k: X = [x(k) (n: 2, or more with an inner loop), zhat(k-1) (3), u(k-1)]; inputs
    [u0(k), n(k)] (n: measurement noise, y_m = y + n feeds the ESO); outputs [y(k), z1(k), u(k)]:

        zhat(k) = Phi zhat(k-1) + Gamma u(k-1) + L (y(k) + n(k)),  z1(k) = zhat_1(k),
        u(k) = (u0(k) - zhat_3(k)) / b0,  x(k+1) = Ad x(k) + Bd u(k).

    ``inner``: per plant, the (num, den) of the inner loop's continuous response H(s) that the plant input goes
    through (:func:`inner_zoh_plant`); None: the plant of eq. (30) alone.
    Returns A (K, n+4, n+4), B (K, n+4, 2), C (K, 3, n+4), D (K, 3, 2).
    """
    a = np.atleast_1d(np.asarray(a, float))
    K = a.size
    wo = np.broadcast_to(np.asarray(omega_o, float), (K,))
    if inner is None:
        Ad, Bd = zoh_plant(a, b, T)
        c = np.broadcast_to(np.array([1.0, 0.0]), (K, 2))
    else:
        Ad, Bd, c = inner_zoh_plant(a, b, inner, T)
    n = Ad.shape[1]
    N = n + 4
    Phi, Gam, L = eso_matrices(wo, b0, T, discretization)
    # zhat(k) = Zs X + L n with Zs = [L c, Phi, Gamma]
    Zs = np.zeros((K, 3, N))
    Zs[:, :, 0:n] = np.einsum("ki,kj->kij", L, c)
    Zs[:, :, n:n + 3] = Phi
    Zs[:, :, n + 3] = Gam
    # u(k) = Us X + (u0 - L3 n) / b0 with Us = -Zs[2] / b0
    Us = -Zs[:, 2, :] / b0
    Du = np.stack([np.full(K, 1.0 / b0), -L[:, 2] / b0], axis=1)      # (K, 2)
    A = np.zeros((K, N, N))
    B = np.zeros((K, N, 2))
    A[:, 0:n, 0:n] = Ad
    A[:, 0:n, :] += np.einsum("ki,kj->kij", Bd, Us)
    B[:, 0:n, :] = np.einsum("ki,kj->kij", Bd, Du)
    A[:, n:n + 3, :] = Zs
    B[:, n:n + 3, 1] = L
    A[:, n + 3, :] = Us
    B[:, n + 3, :] = Du
    C = np.zeros((K, 3, N))
    D = np.zeros((K, 3, 2))
    C[:, 0, 0:n] = c
    C[:, 1, :] = Zs[:, 0, :]
    D[:, 1, 1] = L[:, 0]
    C[:, 2, :] = Us
    D[:, 2, :] = Du
    return A, B, C, D


def sampled_response(w, omega_o, a, b=1.0, b0: float = 1.0, T: float = 0.005,
                     discretization: str = "zoh-current", inner=None) -> np.ndarray:
    """H (F, K, 3, 2): outputs (y, z1, u) from inputs (u0, n) of :func:`sampled_open_loop` at z = exp(jwT)."""
    A, B, C, D = sampled_open_loop(a, b, omega_o, b0, T, discretization, inner)
    w = np.atleast_1d(np.asarray(w, float))
    z = np.exp(1j * w * T)
    n = A.shape[-1]
    M = z[:, None, None, None] * np.eye(n) - A[None]                  # (F, K, n, n)
    X = np.linalg.solve(M, np.broadcast_to(B[None], M.shape[:-1] + (2,)).astype(complex))
    return np.einsum("kij,fkjl->fkil", C, X) + D[None]


def Geq_sampled(w, omega_o, a, b=1.0, b0: float = 1.0, T: float = 0.005, discretization: str = "zoh-current",
                output: str = "y"):
    """The exact u0 -> y (or -> z1) response of the sampled loop at z = exp(j w T), shape (F, K)."""
    H = sampled_response(w, omega_o, a, b, b0, T, discretization)
    return H[..., OUTPUTS.index(output), 0]


def Geq_estimate(w, omega_o, a, b=1.0, b0=1.0):
    """Continuous u0 -> z1 (the ESO's output estimate): G_eq (3wo s^2 + 3wo^2 s + wo^3 + r s^2 (s + a)) / E.

    The plant the GPC sees when it feeds back z1 (``gpc.feedback: estimate``) instead of y (eq. (28)).
    """
    w2, wo = _b(w, omega_o)
    s = _s(w2)
    a = np.asarray(a, float)
    r = b0 / np.asarray(b, float)
    N1 = 3 * wo * s * s + 3 * wo * wo * s + wo ** 3
    return Geq(w, omega_o, a, b, b0) * (N1 + r * s * s * (s + a)) / (s + wo) ** 3


def _feedback_row(C, D, feedback: str):
    if feedback == "measurement":
        return C[:, 0, :], np.ones(C.shape[0])          # y_m = y + n
    if feedback == "estimate":
        return C[:, 1, :], D[:, 1, 1]
    raise ValueError(f"unknown feedback {feedback!r}; allowed: {', '.join(FEEDBACKS)}")


def closed_loop(design: GPCDesign, omega_o, a, b=1.0, b0: float = 1.0, discretization: str = "zoh-current",
                feedback: str = "measurement", inner=None):
    """The whole linear loop r -> y the runner flies, batched over plants: A (K, 8, 8), B (K, 8).

    State at step k: [X (6, see :func:`sampled_open_loop`), f(k-1), u0(k-1)], with f the signal the GPC
    feeds back (y for ``measurement``, eq. (28); the ESO estimate z1 for ``estimate``); y(k) = state[0].
    GPC, eq. (32): u0(k) = P r(k) - q0 f(k) - q1 f(k-1) - t1 u0(k-1).
    """
    q = np.asarray(design.Q_poly, float)
    t = np.asarray(design.T_poly, float)
    if q.size != 2 or t.size != 2:
        raise ValueError("closed_loop expects the first-order C of the double-integrator design")
    q0, q1, t1, P = q[0], q[1], t[1], design.P
    A6, B6, C6, D6 = sampled_open_loop(a, b, omega_o, b0, design.T, discretization, inner)
    Cf, _ = _feedback_row(C6, D6, feedback)
    K, n6 = A6.shape[0], A6.shape[1]      # n6 = 6 without an inner loop
    u0x = np.zeros((K, n6 + 2))
    u0x[:, 0:n6] = -q0 * Cf
    u0x[:, n6] = -q1
    u0x[:, n6 + 1] = -t1
    A = np.zeros((K, n6 + 2, n6 + 2))
    B = np.zeros((K, n6 + 2))
    Bu0 = B6[:, :, 0]
    A[:, 0:n6, 0:n6] = A6
    A[:, 0:n6, :] += np.einsum("ki,kj->kij", Bu0, u0x)
    B[:, 0:n6] = Bu0 * P
    A[:, n6, 0:n6] = Cf
    A[:, n6 + 1, :] = u0x
    B[:, n6 + 1] = P
    return A, B


def siso_response(A, B, C, D, w, T: float) -> np.ndarray:
    """(K, F) frequency response at z = exp(j w T) of the single-input, single-output discrete systems
    x(k+1) = A x(k) + B u(k), y = C x + D u (A (K, N, N), B (K, N), C (K, N), D (K,)), batched."""
    z = np.exp(1j * np.asarray(w, float) * T)
    N = A.shape[-1]
    M = z[None, :, None, None] * np.eye(N) - A[:, None]
    X = np.linalg.solve(M, np.broadcast_to(B[:, None, :, None], M.shape[:-1] + (1,)).astype(complex))[..., 0]
    return np.einsum("kn,kfn->kf", C, X) + D[:, None]


def closed_loop_poles(design: GPCDesign, omega_o, a, b=1.0, b0: float = 1.0,
                      discretization: str = "zoh-current", feedback: str = "measurement", inner=None) -> np.ndarray:
    """Eigenvalues (K, 8 or more) of the sampled closed loop; stable iff all |.| < 1."""
    A, _ = closed_loop(design, omega_o, a, b, b0, discretization, feedback, inner)
    return np.linalg.eigvals(A)


def step_closed_loop(design: GPCDesign, omega_o: float, a: float, n: int, b: float = 1.0, b0: float = 1.0,
                     discretization: str = "zoh-current", feedback: str = "measurement", inner=None) -> np.ndarray:
    """Unit reference step response y(0..n-1) of the exact sampled loop (plant at rest, zero states)."""
    A, B = closed_loop(design, [omega_o], [a], b, b0, discretization, feedback, inner)
    A, B = A[0], B[0]
    x = np.zeros(A.shape[0])
    y = np.empty(n)
    for k in range(n):
        y[k] = x[0]
        x = A @ x + B
    return y


def geq_zoh(omega_o: float, a: float, T: float, b: float = 1.0, b0: float = 1.0):
    """G_eq(s) of eq. (31) sampled with a ZOH: (num, den) in powers of z^-1 (same length)."""
    num, den = geq_polynomials(omega_o, a, b, b0)
    numd, dend, _ = scipy.signal.cont2discrete((num, den), T, method="zoh")
    numd = np.atleast_1d(np.squeeze(numd))
    dend = np.atleast_1d(np.squeeze(dend))
    n = max(numd.size, dend.size)
    numd = np.concatenate([np.zeros(n - numd.size), numd])
    dend = np.concatenate([np.zeros(n - dend.size), dend])
    return numd / dend[0], dend / dend[0]


def step_phi(design: GPCDesign, omega_o: float, a: float, n: int, b: float = 1.0, b0: float = 1.0,
             prefilter_delay: int = 0) -> np.ndarray:
    """Unit step response of Phi = F_p C G_eq / (1 + C G_eq), eq. (45), with G_eq of eq. (31) ZOH-sampled.

    ``prefilter_delay=1`` uses the paper's printed F_p = P z^-1 / Q of eq. (48).
    """
    gn, gd = geq_zoh(omega_o, a, design.T, b, b0)
    q, t = design.Q_poly, design.T_poly
    num, den = phi_polynomials(gn, gn, gd, [q[0]], [q[1]], [t[1]], [design.P])
    num = num[0]
    if prefilter_delay:
        num = np.concatenate([np.zeros(prefilter_delay), num])
    den = np.concatenate([den[0], np.zeros(num.size - den.shape[1])]) if num.size > den.shape[1] else den[0]
    return scipy.signal.lfilter(num, den, np.ones(n))


def sampled_geq_tf(omega_o: float, a: float, b: float = 1.0, b0: float = 1.0, T: float = 0.005,
                   discretization: str = "zoh-current", feedback: str = "measurement"):
    """(num_y, num_f, den) in powers of z^-1 (den[0] = 1): u0 -> y and u0 -> f (the fed-back signal)."""
    A, B, C, D = sampled_open_loop([a], b, omega_o, b0, T, discretization)
    Cf, _ = _feedback_row(C, D, feedback)
    Cout = np.vstack([C[0, 0], Cf[0]])
    num, den = scipy.signal.ss2tf(A[0], B[0][:, :1], Cout, np.zeros((2, 1)))
    # Equal-length arrays in descending powers of z are the coefficients in ascending powers of z^-1.
    den = np.asarray(den, float)
    return np.asarray(num[0], float) / den[0], np.asarray(num[1], float) / den[0], den / den[0]


def phi_polynomials(gy, gf, gd, q0, q1, t1, P):
    """Phi(z^-1) = F_p C G_y / (1 + C G_f) for C = (q0 + q1 z^-1) / (1 + t1 z^-1), F_p = P / (q0 + q1 z^-1).

    G_y = gy / gd (u0 -> y), G_f = gf / gd (u0 -> the fed-back signal; G_f = G_y for eq. (28)).  Q cancels:
    Phi = P g_y / ((1 + t1 z^-1) g_d + (q0 + q1 z^-1) g_f).  Vectorized over candidates:
    q0, q1, t1, P (n,) -> num, den (n, m) in powers of z^-1.
    """
    m = max(np.size(gy), np.size(gf), np.size(gd)) + 1

    def pad(v):
        out = np.zeros(m)
        out[: np.size(v)] = v
        return out

    Gy, Gf, Gd = pad(gy), pad(gf), pad(gd)
    q0, q1, t1, P = (np.atleast_1d(np.asarray(v, float))[:, None] for v in (q0, q1, t1, P))
    den = Gd[None] + t1 * np.roll(Gd, 1)[None] + q0 * Gf[None] + q1 * np.roll(Gf, 1)[None]
    num = P * Gy[None]
    return num, den


def batched_step(num, den, n: int) -> np.ndarray:
    """Unit step responses (k, n) of the filters num/den (k, m) in powers of z^-1 (direct form)."""
    num = np.atleast_2d(np.asarray(num, float))
    den = np.atleast_2d(np.asarray(den, float))
    return np.stack([scipy.signal.lfilter(nu, de, np.ones(n)) for nu, de in zip(num, den)])


def step_iae(num, den, n: int, T: float) -> np.ndarray:
    """IAE of eq. (49), sum |1 - y(k)| T over n samples, of the unit step of each filter (k, m)."""
    num = np.atleast_2d(np.asarray(num, float))
    den = np.atleast_2d(np.asarray(den, float))
    u = np.ones(n)
    out = np.empty(den.shape[0])
    lfilter = scipy.signal.lfilter
    for i in range(den.shape[0]):
        y = lfilter(num[i], den[i], u)
        out[i] = np.abs(1.0 - y).sum() * T
    return out


def step_iae_predictor(a: float, b0: float, T: float, discretization: str, feedback: str, horizon: float):
    """``predict(omega_o, q0, q1, t1, P) -> (k,)``: eq. (49) over ``horizon`` s of the unit step of Phi, eq. (45),
    for the exact sampled loop around the plant ``a`` (b = 1) and candidates (q0, q1, t1, P) (arrays of k);
    the loop's transfer functions made once per omega_o."""
    n_steps = max(1, int(round(horizon / T)))
    loops: dict[float, tuple] = {}

    def predict(omega_o, q0, q1, t1, P):
        wo = float(omega_o)
        if wo not in loops:
            loops[wo] = sampled_geq_tf(wo, a, 1.0, b0, T, discretization, feedback)
        gy, gf, gd = loops[wo]
        num, den = phi_polynomials(gy, gf, gd, q0, q1, t1, P)
        return step_iae(num, den, n_steps, T)
    return predict
