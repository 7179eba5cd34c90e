"""Linear extended state observer, eq. (8)-(11) of the paper, in discrete time.

The continuous observer of eq. (9) with the bandwidth parameterisation of
eq. (11) (beta = 3 wo, 3 wo^2, wo^3, all poles at -wo) estimates, for the
second-order channel y'' = f + b0 u of eq. (7), the output z1, its rate z2 and
the total disturbance z3 = f.

Discretization.  The default is the zero-order-hold *current* observer
(Miklosovic, Radke and Gao 2006; Herbst 2013): the extended plant of eq. (8)
is sampled exactly with a ZOH,

    Ad = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]],   Bd = b0 [T^2/2, T, 0]^T,

and the estimate is predicted with u(k-1) and then corrected with y(k):

    zbar(k) = Ad z(k-1) + Bd u(k-1)
    z(k)    = zbar(k) + L (y(k) - zbar1(k))

so the estimation error obeys e(k) = (I - L C) Ad e(k-1).  L places all three
eigenvalues of (I - L C) Ad at beta = exp(-wo T), the exact image of the
continuous poles at -wo; L = [1 - beta^3, 3/(2T)(1-beta)^2(1+beta), (1-beta)^3/T^2].
It uses y(k) before u(k) is computed, so it adds no sample of delay, and it is
stable for every wo T > 0.  ``discretization="euler"`` gives the forward-Euler
form of eq. (9) used in many autopilots, kept for comparison: its poles sit at
1 - wo T, so it is stable only for wo T < 2 and accurate only well below that
(autopilots bound wo T <= 0.5).

The design (matrices) is a frozen :class:`ESODesign`, computed once; the
per-step update of :class:`ExtendedStateObserver` is scalar arithmetic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import portable

__all__ = ["ESODesign", "design_eso", "ExtendedStateObserver"]

DISCRETIZATIONS = ("zoh-current", "euler")


@dataclass(frozen=True)
class ESODesign:
    """Discrete ESO z(k) = Phi z(k-1) + Gamma u(k-1) + L y(k)."""

    omega_o: float
    b0: float
    T: float
    discretization: str
    Phi: tuple  # 3x3, row-major tuple of tuples
    Gamma: tuple  # 3
    L: tuple  # 3

    def error_matrix(self) -> np.ndarray:
        """The matrix that propagates the estimation error (eigenvalues = observer poles)."""
        return np.array(self.Phi, dtype=float)

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.error_matrix())


def design_eso(omega_o: float, b0: float, T: float, discretization: str = "zoh-current") -> ESODesign:
    """Design the discrete observer for bandwidth ``omega_o`` (rad/s), gain ``b0`` and sample time ``T`` (s)."""
    if not (omega_o > 0 and math.isfinite(omega_o)):
        raise ValueError(f"omega_o must be > 0, got {omega_o!r}")
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"sample time T must be > 0, got {T!r}")
    if not (b0 != 0 and math.isfinite(b0)):
        raise ValueError(f"b0 must be nonzero and finite, got {b0!r}")
    if discretization == "zoh-current":
        Ad = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
        Bd = b0 * np.array([T * T / 2, T, 0.0])
        beta = math.exp(-omega_o * T)
        L = np.array([1 - beta ** 3, 1.5 / T * (1 - beta) ** 2 * (1 + beta), (1 - beta) ** 3 / (T * T)])
        ILC = np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])
        Phi = portable.matmul(ILC, Ad)
        Gamma = portable.matvec(ILC, Bd)
    elif discretization == "euler":
        if omega_o * T >= 2.0:
            raise ValueError(f"omega_o: value {omega_o!r} gives omega_o T = {omega_o * T:g}; the forward-Euler ESO "
                             f"is unstable for omega_o T >= 2 (allowed omega_o < {2.0 / T:g} at T = {T:g})")
        b1, b2, b3 = 3 * omega_o, 3 * omega_o ** 2, omega_o ** 3
        # z(k) = z(k-1) + T (A z(k-1) + B u(k-1) - beta (z1(k-1) - y(k))): uses y(k), like the current form.
        Phi = np.array([[1 - T * b1, T, 0.0], [-T * b2, 1.0, T], [-T * b3, 0.0, 1.0]])
        Gamma = np.array([0.0, T * b0, 0.0])
        L = np.array([T * b1, T * b2, T * b3])
    else:
        raise ValueError(f"unknown ESO discretization {discretization!r}; allowed: {', '.join(DISCRETIZATIONS)}")
    return ESODesign(
        omega_o=float(omega_o), b0=float(b0), T=float(T), discretization=discretization,
        Phi=tuple(tuple(float(v) for v in row) for row in Phi),
        Gamma=tuple(float(v) for v in Gamma), L=tuple(float(v) for v in L),
    )


class ExtendedStateObserver:
    """Per-channel observer state; ``update(y, u_prev)`` returns (z1, z2, z3)."""

    __slots__ = ("design", "z1", "z2", "z3", "_c")

    def __init__(self, design: ESODesign):
        self.design = design
        (p11, p12, p13), (p21, p22, p23), (p31, p32, p33) = design.Phi
        g1, g2, g3 = design.Gamma
        l1, l2, l3 = design.L
        self._c = (p11, p12, p13, p21, p22, p23, p31, p32, p33, g1, g2, g3, l1, l2, l3)
        self.z1 = self.z2 = self.z3 = 0.0

    def reset(self, y0: float = 0.0, rate0: float = 0.0, disturbance0: float = 0.0) -> None:
        self.z1, self.z2, self.z3 = float(y0), float(rate0), float(disturbance0)

    def update(self, y: float, u_prev: float) -> tuple[float, float, float]:
        """Correct with the measurement y(k) and the input u(k-1) applied over the last period."""
        p11, p12, p13, p21, p22, p23, p31, p32, p33, g1, g2, g3, l1, l2, l3 = self._c
        z1, z2, z3 = self.z1, self.z2, self.z3
        n1 = p11 * z1 + p12 * z2 + p13 * z3 + g1 * u_prev + l1 * y
        n2 = p21 * z1 + p22 * z2 + p23 * z3 + g2 * u_prev + l2 * y
        n3 = p31 * z1 + p32 * z2 + p33 * z3 + g3 * u_prev + l3 * y
        self.z1, self.z2, self.z3 = n1, n2, n3
        return n1, n2, n3

    @property
    def state(self) -> tuple[float, float, float]:
        return self.z1, self.z2, self.z3
