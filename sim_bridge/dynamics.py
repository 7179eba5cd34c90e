"""Quadrotor dynamics of eq. (1), allocation eq. (2), disturbances eq. (50), measurement noise.

State (paper frame: x North, y West, z Up; ZYX Euler angles)::

    s = [x, y, z, phi, theta, psi, vx, vy, vz, dphi, dtheta, dpsi]

Eq. (1) integrates Euler-angle rates.  Inputs U1 (collective thrust per unit
mass, m/s^2) and U2..U4 (angular accelerations, rad/s^2) are held constant
over a control period and integrated with classical RK4 at the physics step
(default 1 ms).

Parameter perturbation (Section V-B).  The controllers command U; the
vehicle converts U to rotor voltages with the *nominal* allocation (eq. (2)
inverted with the nominal m, J, k_a, k_c) and the rotors produce the
*true* U = M_true V.  A perturbed vehicle therefore sees a different input
gain b than the b0 the ESO assumes, and different drag and inertia coupling:
the (b - b0) u and a_1 terms of eq. (7).

Disturbances of eq. (50) act on the three attitude accelerations.  Noise
"power" P follows Simulink's band-limited white noise (Section V-B gives
powers, that block's parameter): a sample of variance P / Ts every Ts, held
in between, Ts 0.1 s as the block's default (``convention: simulink``);
``convention: per-period`` draws a sample of variance P / Ts every control
period instead.

Coupling terms.  Eq. (1) prints theta' psi' in all three attitude equations;
the usual Euler-Lagrange model has phi' psi' in the pitch equation and
phi' theta' in the yaw one.  ``coupling: paper`` (default) integrates eq. (1)
as printed, ``coupling: standard`` the usual form.  With J_x = J_y the yaw
coupling vanishes either way.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from companion.control import portable
from companion.control.schema import ConfigError, field

__all__ = [
    "QuadrotorParams", "Perturbation", "DisturbanceParams", "NoiseParams", "allocation_matrix",
    "voltages_from_inputs", "inputs_from_voltages", "paper_disturbance", "QuadrotorDynamics",
    "MeasurementNoise", "STATE_NAMES", "noise_hold", "held_sampler", "held_noise",
]

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "dphi", "dtheta", "dpsi")


@dataclass(frozen=True)
class QuadrotorParams:
    """Table 1, plus k_a (not given in the paper; chosen so hover needs 4.9 V per rotor)."""

    m: float = field(2.0, gt=0, doc="mass, kg")
    kf: float = field(0.012, ge=0, doc="air resistance coefficient")
    Jx: float = field(1.25, gt=0, doc="inertia about x, kg m^2")
    Jy: float = field(1.25, gt=0, doc="inertia about y, kg m^2")
    Jz: float = field(2.5, gt=0, doc="inertia about z, kg m^2")
    g: float = field(9.8, gt=0, doc="gravity, m/s^2")
    ka: float = field(1.0, gt=0, doc="lift per rotor voltage, N/V (assumption: not in Table 1)")
    kc: float = field(0.035, gt=0, doc="torque coefficient, N m/V")
    l: float = field(0.35, gt=0, doc="arm length, m (unused by eq. (1)-(2))")
    coupling: str = field("paper", choices=("paper", "standard"), doc="gyroscopic coupling terms")


@dataclass(frozen=True)
class Perturbation:
    """Relative changes of the true vehicle from the nominal one (0.1 = +10 %)."""

    m: float = field(0.0, gt=-1)
    kf: float = field(0.0, ge=-1)
    Jx: float = field(0.0, gt=-1)
    Jy: float = field(0.0, gt=-1)
    Jz: float = field(0.0, gt=-1)
    ka: float = field(0.0, gt=-1, doc="lift per volt; on a rotor airframe the motor constant")
    kc: float = field(0.0, gt=-1)
    motor_tau: float = field(0.0, gt=-1, doc="rotor time constants (a rotor airframe only)")

    def apply(self, p: QuadrotorParams) -> QuadrotorParams:
        return replace(p, m=p.m * (1 + self.m), kf=p.kf * (1 + self.kf), Jx=p.Jx * (1 + self.Jx),
                       Jy=p.Jy * (1 + self.Jy), Jz=p.Jz * (1 + self.Jz), ka=p.ka * (1 + self.ka),
                       kc=p.kc * (1 + self.kc))

    @property
    def is_zero(self) -> bool:
        return all(getattr(self, k) == 0.0 for k in ("m", "kf", "Jx", "Jy", "Jz", "ka", "kc", "motor_tau"))


@dataclass(frozen=True)
class DisturbanceParams:
    """External attitude disturbances: ``none`` or ``paper`` (eq. (50)), scaled by ``gain``."""

    kind: str = field("none", choices=("none", "paper"))
    gain: float = field(1.0, ge=0)


@dataclass(frozen=True)
class NoiseParams:
    """Band-limited white measurement noise as Simulink's block draws it: variance = power / sample_time, each
    sample held sample_time (default 0.1 s, the block's); ``per-period`` draws one every control period."""

    position_power: float = field(0.0, ge=0, doc="m^2 s")
    attitude_power: float = field(0.0, ge=0, doc="rad^2 s")
    sample_time: float = field(0.1, gt=0, doc="noise sample time Ts, s")
    convention: str = field("simulink", choices=("simulink", "per-period"),
                            doc="simulink: band-limited white noise, each sample held for sample_time (a whole "
                                "number of control periods); per-period: a new sample every control period")

    @property
    def enabled(self) -> bool:
        return self.position_power > 0 or self.attitude_power > 0

    @property
    def position_sigma(self) -> float:
        return math.sqrt(self.position_power / self.sample_time)

    @property
    def attitude_sigma(self) -> float:
        return math.sqrt(self.attitude_power / self.sample_time)


def allocation_matrix(p: QuadrotorParams) -> np.ndarray:
    """Eq. (2): [U1, U2, U3, U4]^T = M [V1, V2, V3, V4]^T."""
    a, c = p.ka, p.kc
    return np.array([
        [a / p.m, a / p.m, a / p.m, a / p.m],
        [0.0, -a / p.Jx, 0.0, a / p.Jx],
        [-a / p.Jy, 0.0, a / p.Jy, 0.0],
        [c / p.Jz, -c / p.Jz, c / p.Jz, -c / p.Jz],
    ])


def voltages_from_inputs(p: QuadrotorParams, U) -> np.ndarray:
    """Inverse of eq. (2) (M is invertible for any positive parameters)."""
    return portable.solve(allocation_matrix(p), np.asarray(U, float))


def inputs_from_voltages(p: QuadrotorParams, V) -> np.ndarray:
    return portable.matvec(allocation_matrix(p), np.asarray(V, float))


def paper_disturbance(t: float) -> tuple[float, float, float]:
    """Eq. (50): d1, d2, d3 at time t (s)."""
    s09 = math.sin(0.9 * t)
    sg09 = (s09 > 0) - (s09 < 0)
    s05 = math.sin(0.5 * t)
    sg05 = (s05 > 0) - (s05 < 0)
    c03 = math.cos(0.3 * t)
    return (float(sg09), sg09 + c03, 0.5 * sg05 + 2.0 * math.cos(0.9 * t) + c03)


# ---------------------------------------------------------------- RK4 of eq. (1), generated once per variant
#
# One control period is n classical RK4 steps with the inputs held.  The rate of each position and
# angle is its velocity or rate state, so a stage needs only the accelerations of eq. (1), written
# once below (_ACCELERATIONS) and expanded into the four stages of a step by _rk4_integrator.  The
# expansion runs without per-stage calls or loops: it is the hot path of every simulation (four
# times per millisecond of simulated flight).

_ACCELERATIONS = """
sph, cph, sth, cth_, sps, cps = sin({ph}), cos({ph}), sin({th}), cos({th}), sin({ps}), cos({ps})
{o}x = U1 * (sth * cph * cps + sph * sps) - a * {vx}
{o}y = U1 * (sth * cph * sps - sph * cps) - a * {vy}
{o}z = U1 * (cph * cth_) - g - a * {vz}
{o}p = cphi * {c1} - kp * {wp} + U2{d1}
{o}t = cth * {c2} - kt * {wt} + U3{d2}
{o}s = cpsi * {c3} - ky * {wy} + U4{d3}
"""


def _stage(o, ph, th, ps, vx, vy, vz, wp, wt, wy, standard, dist):
    c1 = f"({wt} * {wy})"
    c2, c3 = (f"({wp} * {wy})", f"({wp} * {wt})") if standard else (c1, c1)
    d = (f" + {dist}1", f" + {dist}2", f" + {dist}3") if dist else ("", "", "")
    return _ACCELERATIONS.format(o=o, ph=ph, th=th, ps=ps, vx=vx, vy=vy, vz=vz, wp=wp, wt=wt, wy=wy,
                                 c1=c1, c2=c2, c3=c3, d1=d[0], d2=d[1], d3=d[2])


def _rk4_source(standard: bool, disturbed: bool, ground: bool) -> str:
    body = []
    if disturbed:
        body.append("m1, m2, m3 = dist(t + h2)\nf1, f2, f3 = dist(t + dt)\n"
                    "m1 *= gain; m2 *= gain; m3 *= gain; f1 *= gain; f2 *= gain; f3 *= gain")
    d = (lambda name: name) if disturbed else (lambda name: None)
    body.append(_stage("k1", "ph", "th", "ps", "vx", "vy", "vz", "wp", "wt", "wy", standard, d("e")))
    for k, prev, c, dn in ((2, 1, "h2", "m"), (3, 2, "h2", "m"), (4, 3, "dt", "f")):
        rate = "" if k == 2 else str(k - 1)   # the stage angles move with the previous stage's rates
        ang = [f"{a}{k}" for a in ("pa", "ta", "sa")]
        body.append(f"pa{k} = ph + {c} * wp{rate}; ta{k} = th + {c} * wt{rate}; sa{k} = ps + {c} * wy{rate}\n"
                    f"vx{k} = vx + {c} * k{prev}x; vy{k} = vy + {c} * k{prev}y; vz{k} = vz + {c} * k{prev}z\n"
                    f"wp{k} = wp + {c} * k{prev}p; wt{k} = wt + {c} * k{prev}t; wy{k} = wy + {c} * k{prev}s")
        body.append(_stage(f"k{k}", *ang, f"vx{k}", f"vy{k}", f"vz{k}", f"wp{k}", f"wt{k}", f"wy{k}", standard, d(dn)))
    for pos, vel, acc in (("x", "vx", "x"), ("y", "vy", "y"), ("z", "vz", "z"),
                          ("ph", "wp", "p"), ("th", "wt", "t"), ("ps", "wy", "s")):
        body.append(f"{pos} += h6 * ({vel} + 2 * ({vel}2 + {vel}3) + {vel}4)")
    for vel, acc in (("vx", "x"), ("vy", "y"), ("vz", "z"), ("wp", "p"), ("wt", "t"), ("wy", "s")):
        body.append(f"{vel} += h6 * (k1{acc} + 2 * (k2{acc} + k3{acc}) + k4{acc})")
    body.append("t += dt")
    if disturbed:
        body.append("e1, e2, e3 = f1, f2, f3")
    if ground:
        # Resting on the ground: no penetration, sliding or spinning, and level on its legs (roll and pitch those
        # of the ground plane, as a landed airframe sits; the heading stays); it stays until thrust lifts it.
        body.append("if z <= ground:\n    z = ground; ph = th = 0.0; vx = vy = wp = wt = wy = 0.0; vz = max(vz, 0.0); on = True\n"
                    "else:\n    on = False")
    loop = "\n".join(body).replace("\n", "\n        ")
    head = ("def rk4(n, dt, t, x, y, z, ph, th, ps, vx, vy, vz, wp, wt, wy, U1, U2, U3, U4,\n"
            "        a, cphi, cth, cpsi, kp, kt, ky, g, dist, gain, ground):\n"
            "    sin, cos = math.sin, math.cos\n"
            "    h2 = dt / 2\n    h6 = dt / 6\n    on = False\n")
    if disturbed:
        head += "    e1, e2, e3 = dist(t)\n    e1 *= gain; e2 *= gain; e3 *= gain\n"
    return (head + "    for _ in range(n):\n        " + loop +
            "\n    return [x, y, z, ph, th, ps, vx, vy, vz, wp, wt, wy], t, on\n")


@functools.lru_cache(maxsize=None)
def _rk4_integrator(standard: bool, disturbed: bool, ground: bool):
    """The compiled RK4 period integrator for one variant of eq. (1) (coupling, disturbances, ground)."""
    ns = {"math": math}
    exec(compile(_rk4_source(standard, disturbed, ground), f"<eq. (1) RK4 {standard, disturbed, ground}>", "exec"), ns)
    return ns["rk4"]


class QuadrotorDynamics:
    """Eq. (1) integrated by RK4; inputs U are the *commanded* (nominal) U1..U4.

    ``voltage_limits`` (V_min, V_max) bounds the rotor voltages of eq. (2)
    (the realistic profile) with a prioritizing mixer (roll/pitch, then
    thrust, then yaw); ``ground_z`` adds a ground plane at that height.
    """

    def __init__(self, nominal: QuadrotorParams = QuadrotorParams(), perturbation: Perturbation = Perturbation(),
                 disturbance: DisturbanceParams = DisturbanceParams(), physics_dt: float = 0.001,
                 voltage_limits: tuple[float, float] | None = None, ground_z: float | None = None):
        if not (physics_dt > 0):
            raise ConfigError("", "physics_dt", f"value {physics_dt!r} out of range; allowed (0, inf)")
        self.nominal = nominal
        self.true = perturbation.apply(nominal)
        self.dt = float(physics_dt)
        self.disturbance = disturbance
        self.voltage_limits = voltage_limits
        self.ground_z = ground_z
        # U_true = M_true M_nom^-1 U_cmd when the voltages are not clipped.
        M_nom = allocation_matrix(nominal)
        self._M_nom_inv = portable.inv(M_nom)
        self._M_true = allocation_matrix(self.true)
        # The same matrices as rows, for portable.matvec_rows (and eq. (2) itself, the voltages back to U).
        self._rows_nom_inv = self._M_nom_inv.tolist()
        self._rows_true = self._M_true.tolist()
        self._rows_nom = M_nom.tolist()
        self._identity_map = perturbation.is_zero and voltage_limits is None
        p = self.true
        self._c = (p.kf / p.m, (p.Jy - p.Jz) / p.Jx, (p.Jz - p.Jx) / p.Jy, (p.Jx - p.Jy) / p.Jz,
                   p.kf / p.Jx, p.kf / p.Jy, p.kf / p.Jz, p.g, p.coupling == "standard")
        dgain = disturbance.gain if disturbance.kind == "paper" else 0.0
        self.disturbance_gain = dgain
        self._rk4 = _rk4_integrator(p.coupling == "standard", bool(dgain), ground_z is not None)
        self._c_rk4 = self._c[:8] + (paper_disturbance, dgain, ground_z)
        self._steps = {}
        self.t = 0.0
        self.s = [0.0] * 12
        self.applied_inputs = (0.0, 0.0, 0.0, 0.0)
        self._V = None
        self.on_ground = False

    def disturbance_now(self) -> tuple[float, float, float]:
        """Eq. (50)'s disturbance acting now (time ``t``), times its gain: the angular accelerations of roll, pitch
        and yaw, rad/s^2; zeros without one."""
        g = self.disturbance_gain
        if not g:
            return (0.0, 0.0, 0.0)
        d1, d2, d3 = paper_disturbance(self.t)
        return (g * d1, g * d2, g * d3)

    def reset(self, position=(0.0, 0.0, 0.0), attitude=(0.0, 0.0, 0.0), t: float = 0.0) -> None:
        self.s = [float(v) for v in (*position, *attitude)] + [0.0] * 6
        self.t = float(t)
        self.on_ground = self.ground_z is not None and self.s[2] <= self.ground_z

    def true_inputs(self, U) -> tuple[float, float, float, float]:
        """The U the rotors really produce for a commanded U (allocation, clipping, perturbation)."""
        if self._identity_map:
            self._V = None
            return tuple(U)
        if self.voltage_limits is not None:
            V = self._mix_with_priority(U)
        else:
            V = portable.matvec_rows(self._rows_nom_inv, U)
        self._V = V
        return tuple(portable.matvec_rows(self._rows_true, V))

    def _mix_with_priority(self, U) -> list[float]:
        """Rotor voltages within the limits, giving up yaw first, then thrust, then roll/pitch.

        As a multicopter mixer does: roll and pitch are kept (scaled down only
        if their spread alone exceeds the voltage range), the collective is
        shifted to make room for them, and yaw gets what headroom is left.
        Plain Python on the four rotors (each operation correctly rounded, as numpy's element-wise ones).
        """
        lo, hi = self.voltage_limits
        u0, u1, u2, u3 = U
        rows = self._rows_nom_inv
        base = [r[0] * u0 for r in rows]
        rp = [r[1] * u1 + r[2] * u2 for r in rows]
        yaw = [r[3] * u3 for r in rows]
        spread = max(rp) - min(rp)
        if spread > hi - lo:
            scale = (hi - lo) / spread
            rp = [v * scale for v in rp]
        V = [b + v for b, v in zip(base, rp)]
        top = max(V)
        if top > hi:
            V = [v - (top - hi) for v in V]
        bottom = min(V)
        if bottom < lo:
            V = [v + (lo - bottom) for v in V]
        # Largest share s of the yaw demand that keeps every rotor in range.
        s = 1.0
        for v, dy in zip(V, yaw):
            if dy > 0 and v + dy > hi:
                s = min(s, (hi - v) / dy)
            elif dy < 0 and v + dy < lo:
                s = min(s, (lo - v) / dy)
        s = max(s, 0.0)
        return [min(max(v + s * dy, lo), hi) for v, dy in zip(V, yaw)]

    @property
    def voltages(self) -> tuple[float, float, float, float]:
        """Rotor voltages of the last period (eq. (2) inverted with the nominal parameters, then clipped)."""
        if self._V is None:
            return tuple(portable.matvec_rows(self._rows_nom_inv, self.applied_inputs))
        return tuple(self._V)

    def nominal_inputs_from_voltages(self) -> tuple[float, float, float, float]:
        """The commanded-frame U that the (possibly clipped) voltages correspond to, for ESO feedback."""
        return tuple(portable.matvec_rows(self._rows_nom, self.voltages))

    def advance(self, U, duration: float) -> None:
        """Hold U for ``duration`` seconds (a whole number of physics steps)."""
        n = self._steps.get(duration)
        if n is None:
            n = int(round(duration / self.dt))
            if n < 1 or abs(n * self.dt - duration) > 1e-9:
                raise ValueError(f"duration {duration} is not a whole number of physics steps of {self.dt}")
            self._steps[duration] = n
        U1, U2, U3, U4 = U
        if not (-1e9 < U1 < 1e9 and -1e9 < U2 < 1e9 and -1e9 < U3 < 1e9 and -1e9 < U4 < 1e9):  # also NaN
            raise ValueError(f"input U = {tuple(U)} is not finite or out of any physical range")
        if not self._identity_map:
            U1, U2, U3, U4 = self.true_inputs(U)
        else:
            self._V = None
        self.applied_inputs = (U1, U2, U3, U4)
        self.s, self.t, on = self._rk4(n, self.dt, self.t, *self.s, U1, U2, U3, U4, *self._c_rk4)
        if self.ground_z is not None:
            self.on_ground = on

    @property
    def position(self):
        return tuple(self.s[0:3])

    @property
    def attitude(self):
        return tuple(self.s[3:6])

    @property
    def velocity(self):
        return tuple(self.s[6:9])

    @property
    def euler_rates(self):
        return tuple(self.s[9:12])


def noise_hold(noise: NoiseParams, T: float) -> int:
    """Control periods each noise sample is held: Ts / T for Simulink's band-limited white noise (a sample of
    variance P / Ts every Ts, held), Ts a whole number of control periods; 1 per period, and without noise."""
    if noise.convention == "per-period" or not noise.enabled:
        return 1
    n = noise.sample_time / T
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ConfigError("", "conditions.noise.sample_time", f"value {noise.sample_time} is not a whole number of "
                          f"control periods T={T}; allowed with convention: simulink: a multiple of T")
    return int(round(n))


def held_noise(noise, T: float):
    """The per-period sampler of a noise source (``noise.sample``, ``noise.params``): its samples held as its
    convention says (:func:`noise_hold`)."""
    return held_sampler(noise.sample, noise_hold(noise.params, T))


def held_sampler(sample, hold: int):
    """``sample`` drawn every ``hold``-th call and repeated in between (the zero-order hold of a noise block)."""
    if hold == 1:
        return sample
    held = [None, 0]

    def draw():
        if held[1] == 0:
            held[0] = sample()
        held[1] = (held[1] + 1) % hold
        return held[0]
    return draw


class MeasurementNoise:
    """Seeded white noise for the six measured outputs (x, y, z, phi, theta, psi)."""

    BATCH = 4096

    def __init__(self, params: NoiseParams, seed: int):
        self.params = params
        self.rng = np.random.default_rng(seed)
        self._sig = np.array([params.position_sigma] * 3 + [params.attitude_sigma] * 3)
        self._enabled = params.enabled
        self._buf = None
        self._i = self.BATCH

    def sample(self) -> tuple[float, ...]:
        if not self._enabled:
            return (0.0,) * 6
        if self._i >= self.BATCH:
            self._buf = (self.rng.standard_normal((self.BATCH, 6)) * self._sig).tolist()
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return tuple(row)
