"""A rigid-body multirotor with first-order rotors: the physics of an airframe of model ``rotors``.

What PX4's Gazebo simulation flies for its x500 (gz-sim's MulticopterMotorModel on each rotor of
PX4-gazebo-models ``models/x500_base/model.sdf``), reduced to what a position and attitude loop feel:

* rotor i's speed w_i follows its command u_i w_max (u_i in [0, 1]) with a first-order lag, time
  constant ``time_constant_up`` when speeding up and ``time_constant_down`` when slowing down (solved
  exactly over a physics step);
* its thrust k_f w_i^2 acts along the body's -z, its drag moment k_m k_f w_i^2 about z with the sign
  of its spin (:attr:`companion.airframe.Airframe.effectiveness`);
* Newton-Euler in NED/FRD: m v' = R f + m g e_z + f_drag, J w' = tau - w x J w, q' = q (0, w) / 2,
  integrated by classical RK4 at the physics step with the rotor forces of the step held;
* drag on the airspeed v_a = R^T (v - v_air) (body frame; v_air the wind of :mod:`sim_bridge.wind`, held
  over the step): body drag -D v_a - C v_a |v_a| per axis, and rotor drag -c sum_i |w_i| (v_a,x, v_a,y, 0),
  the force gz-sim's MulticopterMotorModel applies on each rotor (rotorDragCoefficient), across the rotor
  axis (body z) and proportional to the rotor's speed;
* a ground plane at z = 0 (paper frame) as :mod:`sim_bridge.dynamics` has it: no penetration, level on
  its legs, at rest until thrust lifts it.

Not modelled: rotor inertia and gyroscopic moments, blade flapping and the rolling moment of rotor drag,
ground effect.

The state the vehicle reads is the paper-frame 12-vector of :mod:`sim_bridge.dynamics`
(x, y, z, phi, theta, psi, their rates), so telemetry, the land detector and the rules are the same
for both physics.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from companion.airframe import Airframe
from companion.control import portable
from companion.control.px4 import pseudo_inverse
from companion.control.schema import ConfigError
from mavlink_defs import frames
from sim_bridge.dynamics import Perturbation

__all__ = ["RotorcraftDynamics", "perturbed", "fly_inner_loops", "fly_own_law"]


def perturbed(a: Airframe, p: Perturbation) -> Airframe:
    """The true airframe of a drawn vehicle: mass ``m``, inertias ``Jx``..``Jz``, motor constant ``ka`` (the
    lift per command, as eq. (2)'s k_a) and both rotor time constants ``motor_tau`` changed by their fractions."""
    J = a.inertia
    return replace(a, mass=a.mass * (1 + p.m), inertia=(J[0] * (1 + p.Jx), J[1] * (1 + p.Jy), J[2] * (1 + p.Jz)),
                   motor_constant=a.motor_constant * (1 + p.ka),
                   time_constant_up=a.time_constant_up * (1 + p.motor_tau),
                   time_constant_down=a.time_constant_down * (1 + p.motor_tau))


class RotorcraftDynamics:
    """Rigid body and rotors of an airframe; :meth:`advance_motors` holds motor commands for one physics step."""

    def __init__(self, airframe: Airframe, g: float, physics_dt: float = 0.001, ground_z: float | None = None,
                 perturbation: Perturbation = Perturbation()):
        if airframe.model != "rotors":
            raise ConfigError("", "airframe", f"{airframe.name!r} is model {airframe.model}; this physics flies rotors")
        if not (physics_dt > 0):
            raise ConfigError("", "physics_dt", f"value {physics_dt!r} out of range; allowed (0, inf)")
        self.nominal = airframe
        self.true = a = perturbed(airframe, perturbation)
        self.g = float(g)
        self.dt = float(physics_dt)
        self.ground_z = ground_z
        self.n = len(a.rotors)
        B = a.effectiveness
        self._B = [list(row) for row in B]
        self.allocation_pinv = pseudo_inverse(airframe.effectiveness)
        self._kf = a.motor_constant
        self._wmax = a.max_rotor_speed
        self._wmin = a.min_rotor_speed
        self.outputs = (0.0,) * self.n     # the last motor commands, 0..1
        self._decay_up = math.exp(-self.dt / a.time_constant_up)
        self._decay_down = math.exp(-self.dt / a.time_constant_down)
        self._m = a.mass
        self._J = tuple(a.inertia)
        self._drag = tuple(a.drag)
        self._drag2 = tuple(a.quadratic_drag)
        self._rotor_drag = a.rotor_drag
        self._has_drag = any(self._drag) or any(self._drag2) or a.rotor_drag > 0
        self.air = (0.0, 0.0, 0.0)        # the wind's velocity, NED m/s (sim_bridge.wind), held over each step
        self._rotor_speed_sum = 0.0       # sum |w_i| of the step (formed only with rotor drag)
        self.t = 0.0
        self.w = [0.0] * self.n           # rotor speeds, rad/s
        self.on_ground = False
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, position=(0.0, 0.0, 0.0), attitude=(0.0, 0.0, 0.0), t: float = 0.0) -> None:
        """At rest at a paper-frame position and attitude (x, y, z; phi, theta, psi), rotors stopped."""
        roll, pitch, yaw = frames.paper_euler_to_ned_euler(*attitude)
        self.p = list(frames.paper_to_ned(position))
        self.v = [0.0, 0.0, 0.0]
        self.q = list(frames.euler_to_quaternion(roll, pitch, yaw))
        self.om = [0.0, 0.0, 0.0]
        self.w = [0.0] * self.n
        self._psi = float(attitude[2])
        self._s = None
        self.t = float(t)
        self.on_ground = self.ground_z is not None and -self.p[2] <= self.ground_z

    @property
    def s(self) -> list[float]:
        """The paper-frame state [x, y, z, phi, theta, psi, vx, vy, vz, dphi, dtheta, dpsi], formed once per
        physics step (the vehicle reads it several times a period)."""
        if self._s is None:
            self._s = self._paper_state()
        return self._s

    def _paper_state(self) -> list[float]:
        roll, pitch, yaw = frames.quaternion_to_euler(self.q)
        phi, theta, psi = frames.ned_euler_to_paper_euler(roll, pitch, yaw)
        self._psi = psi = frames.wrap_near(psi, self._psi)      # continuous heading, as eq. (1) integrates it
        rates = frames.frd_body_rates_to_paper_rates(phi, theta, *self.om)
        p, v = self.p, self.v
        return [p[0], -p[1], -p[2], phi, theta, psi, v[0], -v[1], -v[2], *rates]

    @property
    def rotor_thrusts(self) -> list[float]:
        kf = self._kf
        return [kf * w * w for w in self.w]

    def wrench(self) -> tuple[float, float, float, float]:
        """(roll, pitch, yaw moment in FRD, N m; thrust, N) of the rotors now."""
        f = self.rotor_thrusts
        out = []
        for row in self._B:
            acc = 0.0
            for b, fi in zip(row, f):
                acc += b * fi
            out.append(acc)
        return tuple(out)

    # ------------------------------------------------------------------ one physics step
    def advance_motors(self, u) -> None:
        """Hold motor commands ``u`` (n values, clipped to [0, 1]: rotor speed w_min + (w_max - w_min) u) for one
        physics step; ``None``: disarmed, the rotors' command is 0 rad/s."""
        du, dd = self._decay_up, self._decay_down
        w = self.w
        if u is None:
            self.outputs = (0.0,) * self.n
        else:
            self.outputs = tuple(u)
        lo, span = self._wmin, self._wmax - self._wmin
        for i in range(self.n):
            if u is None:
                target = 0.0
            else:
                ui = u[i]
                if not (-1e9 < ui < 1e9):
                    raise ValueError(f"motor command {ui!r} is not finite")
                target = lo + (0.0 if ui < 0.0 else 1.0 if ui > 1.0 else ui) * span
            k = du if target > w[i] else dd
            w[i] = target + (w[i] - target) * k
        tx, ty, tz, thrust = self.wrench()
        if self._rotor_drag:
            self._rotor_speed_sum = portable.add_up(abs(wi) for wi in w)
        self._rk4(tx, ty, tz, thrust)
        self._s = None
        self.t += self.dt
        if self.ground_z is not None:
            self._ground()

    def _drag_force(self, v, q) -> tuple[float, float, float]:
        """The drag force (NED, N) at velocity v and attitude q in the step's wind (see the module docstring)."""
        air = self.air
        vb = frames.quaternion_rotate_inverse(q, (v[0] - air[0], v[1] - air[1], v[2] - air[2]))
        (dx, dy, dz), (cx, cy, cz) = self._drag, self._drag2
        rd = self._rotor_drag * self._rotor_speed_sum
        fb = (-(dx + cx * abs(vb[0]) + rd) * vb[0], -(dy + cy * abs(vb[1]) + rd) * vb[1],
              -(dz + cz * abs(vb[2])) * vb[2])
        return frames.quaternion_rotate(q, fb)

    def drag_force(self) -> tuple[float, float, float]:
        """The drag force now (NED, N): what the wind does to the vehicle, for the record."""
        if not self._has_drag:
            return (0.0, 0.0, 0.0)
        if self._rotor_drag:
            self._rotor_speed_sum = portable.add_up(abs(w) for w in self.w)
        return self._drag_force(self.v, self.q)

    def _derivative(self, tx, ty, tz, thrust):
        """The rigid body's derivative with the rotor wrench held, as a function of the state's scalars
        (vx, vy, vz, qw, qx, qy, qz, p, q, r) -> (v', q', omega') flattened: Newton-Euler with the drag of
        :meth:`_drag_force`, written out on scalars (the hot path of every rotor-airframe flight) with its
        arithmetic and :func:`mavlink_defs.frames.quaternion_rotate`'s, operation for operation
        (``tests/test_x500.py`` holds the two equal to the bit)."""
        m, g = self._m, self.g
        Jx, Jy, Jz = self._J
        jzy, jxz, jyx = Jz - Jy, Jx - Jz, Jy - Jx
        drag = self._has_drag
        (dx, dy, dz), (cx, cy, cz) = self._drag, self._drag2
        rd = self._rotor_drag * self._rotor_speed_sum
        ax_, ay_, az_ = self.air
        nth = -thrust

        def deriv(vx, vy, vz, qw, qx, qy, qz, p, r_, s):
            # body z axis in NED (third column of R(q)); thrust acts along -z_body
            zx = 2 * (qx * qz + qw * qy)
            zy = 2 * (qy * qz - qw * qx)
            zz = 1 - 2 * (qx * qx + qy * qy)
            ax = nth * zx / m
            ay = nth * zy / m
            az = nth * zz / m + g
            if drag:
                # v_a = q* (v - v_air) q, the body drag on it, rotated back: q f q*
                ux, uy, uz = vx - ax_, vy - ay_, vz - az_
                nx, ny, nz = -qx, -qy, -qz
                t1 = 2 * (ny * uz - nz * uy)
                t2 = 2 * (nz * ux - nx * uz)
                t3 = 2 * (nx * uy - ny * ux)
                b0 = ux + qw * t1 + (ny * t3 - nz * t2)
                b1 = uy + qw * t2 + (nz * t1 - nx * t3)
                b2 = uz + qw * t3 + (nx * t2 - ny * t1)
                f0 = -(dx + cx * abs(b0) + rd) * b0
                f1 = -(dy + cy * abs(b1) + rd) * b1
                f2 = -(dz + cz * abs(b2)) * b2
                t1 = 2 * (qy * f2 - qz * f1)
                t2 = 2 * (qz * f0 - qx * f2)
                t3 = 2 * (qx * f1 - qy * f0)
                ax += (f0 + qw * t1 + (qy * t3 - qz * t2)) / m
                ay += (f1 + qw * t2 + (qz * t1 - qx * t3)) / m
                az += (f2 + qw * t3 + (qx * t2 - qy * t1)) / m
            return (ax, ay, az,
                    0.5 * (-qx * p - qy * r_ - qz * s), 0.5 * (qw * p + qy * s - qz * r_),
                    0.5 * (qw * r_ - qx * s + qz * p), 0.5 * (qw * s + qx * r_ - qy * p),
                    (tx - jzy * r_ * s) / Jx, (ty - jxz * s * p) / Jy, (tz - jyx * p * r_) / Jz)
        return deriv

    def _deriv(self, v, q, om, tx, ty, tz, thrust):
        """(v', q', omega') at one state (the step's wind and rotor speeds held)."""
        k = self._derivative(tx, ty, tz, thrust)(*v, *q, *om)
        return k[0:3], k[3:7], k[7:10]

    def _rk4(self, tx, ty, tz, thrust) -> None:
        """One classical RK4 step of the rigid body with the rotor wrench held."""
        h = self.dt
        deriv = self._derivative(tx, ty, tz, thrust)
        px, py, pz = self.p
        vx, vy, vz = self.v
        qw, qx, qy, qz = self.q
        ox, oy, oz = self.om
        hh = 0.5 * h
        k1 = deriv(vx, vy, vz, qw, qx, qy, qz, ox, oy, oz)
        v2 = (vx + hh * k1[0], vy + hh * k1[1], vz + hh * k1[2])
        k2 = deriv(*v2, qw + hh * k1[3], qx + hh * k1[4], qy + hh * k1[5], qz + hh * k1[6],
                   ox + hh * k1[7], oy + hh * k1[8], oz + hh * k1[9])
        v3 = (vx + hh * k2[0], vy + hh * k2[1], vz + hh * k2[2])
        k3 = deriv(*v3, qw + hh * k2[3], qx + hh * k2[4], qy + hh * k2[5], qz + hh * k2[6],
                   ox + hh * k2[7], oy + hh * k2[8], oz + hh * k2[9])
        v4 = (vx + h * k3[0], vy + h * k3[1], vz + h * k3[2])
        k4 = deriv(*v4, qw + h * k3[3], qx + h * k3[4], qy + h * k3[5], qz + h * k3[6],
                   ox + h * k3[7], oy + h * k3[8], oz + h * k3[9])
        h6 = h / 6
        self.p = [px + h6 * (vx + 2 * (v2[0] + v3[0]) + v4[0]), py + h6 * (vy + 2 * (v2[1] + v3[1]) + v4[1]),
                  pz + h6 * (vz + 2 * (v2[2] + v3[2]) + v4[2])]
        x = (vx, vy, vz, qw, qx, qy, qz, ox, oy, oz)
        n = [x[i] + h6 * (k1[i] + 2 * (k2[i] + k3[i]) + k4[i]) for i in range(10)]
        self.v = n[0:3]
        norm = math.sqrt(n[3] * n[3] + n[4] * n[4] + n[5] * n[5] + n[6] * n[6])
        self.q = [n[3] / norm, n[4] / norm, n[5] / norm, n[6] / norm]
        self.om = n[7:10]

    def advance(self, duration: float, u=None) -> None:
        """Hold motor commands ``u`` (None: disarmed) for ``duration`` (a whole number of physics steps)."""
        for _ in range(_steps(duration, self.dt)):
            self.advance_motors(u)

    def _ground(self) -> None:
        """Resting on the ground: level on its legs (the heading kept), no sinking, sliding or spinning."""
        if -self.p[2] <= self.ground_z:
            roll, pitch, yaw = frames.quaternion_to_euler(self.q)
            self.p[2] = -self.ground_z
            self.q = list(frames.euler_to_quaternion(0.0, 0.0, yaw))
            self.v = [0.0, 0.0, min(self.v[2], 0.0)]
            self.om = [0.0, 0.0, 0.0]
            self.on_ground = True
        else:
            self.on_ground = False


def _steps(duration: float, dt: float) -> int:
    n = int(round(duration / dt))
    if n < 1 or abs(n * dt - duration) > 1e-9:
        raise ValueError(f"duration {duration} is not a whole number of physics steps of {dt}")
    return n


def fly_inner_loops(dyn: RotorcraftDynamics, loops, q_sp, thrust: float, duration: float, landed: bool = False,
                    rate_sp=None, yawspeed_ff: float = 0.0) -> None:
    """``duration`` of flight: PX4's inner loops (:class:`companion.control.px4.InnerLoops`) at their rate on the
    true attitude and body rates (what EKF2 and the gyro give them, without noise), each tick's motor commands held
    for the physics steps up to the next tick."""
    per_tick = _steps(loops.dt, dyn.dt)
    for _ in range(_steps(duration, loops.dt)):
        u = loops.step(dyn.q, dyn.om, q_sp, thrust, yawspeed_ff, landed, rate_sp)
        for _ in range(per_tick):
            dyn.advance_motors(u)


def fly_own_law(dyn: RotorcraftDynamics, U, duration: float) -> None:
    """``duration`` of flight on the paper's attitude law's inputs U = (U1, U2, U3, U4) (m/s^2, rad/s^2, paper
    frame): the wrench m U1 and J (U2, -U3, -U4) (FRD) of the *nominal* airframe, as eq. (2) inverted with the
    nominal parameters, split over the rotors by the pseudo-inverse of their effectiveness, each rotor's thrust
    turned into its command (w = sqrt(f / k_f)) and held."""
    a = dyn.nominal
    J = a.inertia
    f = portable.matvec(dyn.allocation_pinv, np.array([J[0] * U[1], -J[1] * U[2], -J[2] * U[3], a.mass * U[0]]))
    span = a.max_rotor_speed - a.min_rotor_speed
    u = [(math.sqrt(max(fi, 0.0) / a.motor_constant) - a.min_rotor_speed) / span for fi in f.tolist()]
    dyn.advance(duration, u)
