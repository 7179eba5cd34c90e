"""Controller parameter sets, with the paper's values (Section V) as the defaults.

This is the one place where the paper's controller numbers live.  A loop
(``position`` or ``attitude``) has one controller kind and the parameters of
all three laws, so the kind can be switched without losing the others:

    position:                       # x, y, z
      controller: adrc-gpc          # adrc-gpc | adrc | pid
      eso: {omega_o: 23.4, b0: 1.0}
      adrc: {omega_c: 2.8}           # + omega_o: ADRC's own ESO bandwidth (default: the loop's eso)
      gpc: {N: 200, Nu: 20, lam: 0.001, alpha: 0.9}   # + constraints: qp, solver, du_max
      pid: {x: {kp: 6, ki: 0, kd: 4}, y: {...}, z: {...}}

A controller parameter file (as written by ``adrc-sitl tune auto``) is a
mapping with ``position`` and/or ``attitude`` keys of this shape, plus an
optional ``T``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from .constrained import SOLVERS, require_osqp
from .eso import DISCRETIZATIONS
from .laws import ADRCGPCController
from .schema import ConfigError, field

__all__ = [
    "CONTROLLER_KINDS", "ESOParams", "ADRCParams", "GPCParams", "PIDGains", "PositionPID", "AttitudePID",
    "PositionLoopParams", "AttitudeLoopParams", "ControllerParams", "FEEDBACKS", "THRUST_ANGLES", "law_eso",
]

CONTROLLER_KINDS = ("adrc-gpc", "adrc", "pid")
FEEDBACKS = ADRCGPCController.FEEDBACKS     # the output the GPC law feeds back: the ESO estimate z1, or y
THRUST_ANGLES = ("desired", "measured", "measured-bounded")    # the attitude eq. (4) is evaluated at


@dataclass(frozen=True)
class ESOParams:
    omega_o: float = field(23.4, gt=0, doc="ESO bandwidth, rad/s (eq. 11)")
    b0: float = field(1.0, gt=0, doc="estimated input gain (eq. 7)")
    discretization: str = field("zoh-current", choices=DISCRETIZATIONS, doc="discrete ESO form")


@dataclass(frozen=True)
class ADRCParams:
    omega_c: float = field(2.8, gt=0, doc="controller bandwidth, rad/s")
    omega_o: float | None = field(None, gt=0, doc="ADRC's own ESO bandwidth, rad/s (b0 and the discretization "
                                                  "are the loop's eso's); null: the loop's eso (ADRC-GPC's)")


@dataclass(frozen=True)
class GPCParams:
    N: int = field(200, ge=1, le=5000, doc="prediction horizon")
    Nu: int = field(20, ge=1, le=2000, doc="control horizon, 1 <= Nu <= N")
    lam: float = field(0.001, gt=0, doc="control weighting lambda > 0 (eq. 23)")
    alpha: float = field(0.9, ge=0, lt=1, doc="reference softening factor, 0 <= alpha < 1 (eq. 24)")
    feedback: str = field("estimate", choices=FEEDBACKS,
                          doc="output the GPC law feeds back: ESO estimate z1, or the measured y (eq. 28)")
    constraints: str = field("none", choices=("none", "qp"),
                             doc="none: the closed-form law (28); qp: the cost (23) solved each period as a QP "
                                 "under the input limits the loop gives at run time and du_max")
    solver: str = field("active-set", choices=SOLVERS,
                        doc="QP solver with constraints: qp: exact dual active-set (numpy), or OSQP (extra 'qp')")
    du_max: float | None = field(None, gt=0,
                                 doc="rate limit |u0(k) - u0(k-1)| per period with constraints: qp; null = none")
    preview: bool = field(True, doc="where the reference is known ahead (a mission's): the cost of eq. (23) tracks "
                                    "the future reference r(k+j), softened by alpha, not r(k) held; the paper's "
                                    "experiments fly without (their readings)")

    def __post_init__(self):
        if self.Nu > self.N:
            raise ConfigError("", "Nu", f"value {self.Nu} out of range; allowed [1, N={self.N}] (Nu <= N)")
        if self.constraints == "qp" and self.solver == "osqp":
            require_osqp("solver")


@dataclass(frozen=True)
class PIDGains:
    kp: float = field(0.0, doc="proportional gain")
    ki: float = field(0.0, doc="integral gain")
    kd: float = field(0.0, doc="derivative gain")


@dataclass(frozen=True)
class PositionPID:
    x: PIDGains = field(default_factory=lambda: PIDGains(6.0, 0.0, 4.0))
    y: PIDGains = field(default_factory=lambda: PIDGains(6.0, 0.0, 4.0))
    z: PIDGains = field(default_factory=lambda: PIDGains(4.0, 0.5, 4.0))


@dataclass(frozen=True)
class AttitudePID:
    phi: PIDGains = field(default_factory=lambda: PIDGains(150.0, 200.0, 30.0))
    theta: PIDGains = field(default_factory=lambda: PIDGains(150.0, 200.0, 20.0))
    psi: PIDGains = field(default_factory=lambda: PIDGains(150.0, 200.0, 20.0))


@dataclass(frozen=True)
class PositionLoopParams:
    controller: str = field("adrc-gpc", choices=CONTROLLER_KINDS)
    eso: ESOParams = field(default_factory=lambda: ESOParams(omega_o=23.4, b0=1.0))
    adrc: ADRCParams = field(default_factory=lambda: ADRCParams(omega_c=2.8))
    gpc: GPCParams = field(default_factory=lambda: GPCParams(N=200, Nu=20, lam=0.001, alpha=0.9))
    pid: PositionPID = field(default_factory=PositionPID)
    feedforward: bool = field(True, doc="ADRC and PID: the reference's rate and acceleration where they are known "
                                        "(a mission's path, the shaped reference) fed forward (companion.control."
                                        "laws.Tracking); the paper's experiments fly without (their readings)")
    tilt_filter: float = field(0.0, ge=0, le=1000,
                               doc="cutoff, rad/s, of a second-order low-pass on the roll/pitch set-points the loop "
                                   "sends (reference shaping for the attitude loop); 0: none (the paper)")
    external_observer: float = field(12.0, ge=0, le=100,
                                     doc="bandwidth, rad/s, of the external-force observer beside the loop "
                                         "(companion.control.external: the measured velocity extended by a force, its "
                                         "input the acceleration eq. (3) gives at the measured attitude; recorded and "
                                         "sent, never fed back); 0: none")
    thrust_angles: str = field("desired", choices=THRUST_ANGLES,
                               doc="the roll and pitch eq. (4) divides U_z by: the desired ones of eq. (5)-(6) (the "
                                   "paper), the measured ones, or the measured ones with cos phi cos theta floored at "
                                   "cos 60 deg (measured-bounded); the division comes after the thrust and tilt "
                                   "limits, so U1 may leave the thrust range (the vehicle's range still clamps it)")

    def __post_init__(self):
        if self.thrust_angles != "desired" and self.tilt_filter > 0:
            raise ConfigError("", "thrust_angles", f"value {self.thrust_angles!r} (an experiment's readings.angles) "
                              "not allowed with tilt_filter > 0 (eq. (4) needs the unfiltered desired angles); "
                              "allowed: desired")


@dataclass(frozen=True)
class AttitudeLoopParams:
    controller: str = field("adrc-gpc", choices=CONTROLLER_KINDS)
    eso: ESOParams = field(default_factory=lambda: ESOParams(omega_o=37.5, b0=1.0))
    adrc: ADRCParams = field(default_factory=lambda: ADRCParams(omega_c=80.0))
    gpc: GPCParams = field(default_factory=lambda: GPCParams(N=1000, Nu=200, lam=1e-9, alpha=0.4))
    pid: AttitudePID = field(default_factory=AttitudePID)


def law_eso(loop: "PositionLoopParams | AttitudeLoopParams", kind: str) -> ESOParams:
    """The ESO a loop's law of ``kind`` runs on: the loop's ``eso``, with ADRC's own bandwidth where it has one."""
    if kind == "adrc" and loop.adrc.omega_o is not None:
        return replace(loop.eso, omega_o=loop.adrc.omega_o)
    return loop.eso


@dataclass(frozen=True)
class ControllerParams:
    """Both loops and the control period; the shape of a controller parameter file."""

    T: float = field(0.005, gt=0, le=1.0, doc="control period, s")
    position: PositionLoopParams = field(default_factory=PositionLoopParams)
    attitude: AttitudeLoopParams = field(default_factory=AttitudeLoopParams)
