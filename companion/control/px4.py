"""PX4's multicopter inner loops as pure laws: attitude P, rate PID with its filters, control allocation.

Written from PX4-Autopilot's sources (the parameter names are PX4's, the defaults those of its Gazebo x500
airframe, ``ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500`` over the modules' defaults):

* :class:`AttitudeControl` follows ``src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp``: the
  thrust direction (reduced attitude) is corrected first and yaw is mixed in with the weight MC_YAW_WEIGHT;
  the error quaternion times the gains MC_ROLL_P, MC_PITCH_P, MC_YAW_P (the yaw gain divided by the yaw
  weight, as ``setProportionalGain`` does) is the body-rate set-point, plus the yaw-rate feed-forward,
  limited to MC_*RATE_MAX;
* :class:`RateControl` follows ``src/lib/rate_control/rate_control.cpp``: torque = P e + I + FF r_sp - D a
  with a the filtered angular acceleration, the integrator scaled by 1 - (e / 400 deg/s)^2, frozen in the
  direction the allocator saturates and while landed, limited to MC_*R_INT_LIM; the gains are K (P, I, D)
  as in MulticopterRateControl (MC_ROLLRATE_K etc.);
* :class:`LowPass2` is PX4's second-order Butterworth low-pass (``math::LowPassFilter2p``) used on the gyro
  (IMU_GYRO_CUTOFF) and on the angular acceleration of the D term (IMU_DGYRO_CUTOFF);
* :class:`Allocator` follows the control allocator's pseudo-inverse with normalized roll/pitch/yaw/thrust
  columns (``ControlAllocationPseudoInverse``) and its sequential desaturation with airmode off
  (``ControlAllocationSequentialDesaturation``): thrust and roll/pitch are kept first, yaw gives way.

Frames are PX4's: NED world, FRD body, Hamilton quaternions (w, x, y, z) rotating body vectors into NED.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control import portable
from companion.control.schema import field

__all__ = ["Px4InnerParams", "AttitudeControl", "RateControl", "LowPass2", "Allocator", "PX4_PARAM_FIELDS",
           "quat_mul", "quat_conj", "AlphaFilter", "InnerLoops", "pseudo_inverse"]


@dataclass(frozen=True)
class Px4InnerParams:
    """PX4's MC_* and IMU_* parameters of the inner loops (names lower-cased), x500 defaults."""

    mc_roll_p: float = field(4.0, ge=0, le=12, doc="roll angle gain, 1/s")
    mc_pitch_p: float = field(4.0, ge=0, le=12, doc="pitch angle gain, 1/s")
    mc_yaw_p: float = field(2.8, ge=0, le=5, doc="yaw angle gain, 1/s")
    mc_yaw_weight: float = field(0.4, ge=0, le=1, doc="yaw weight of the attitude error")
    mc_rollrate_p: float = field(0.15, ge=0, le=0.6)
    mc_rollrate_i: float = field(0.2, ge=0)
    mc_rollrate_d: float = field(0.003, ge=0, le=0.01)
    mc_rollrate_ff: float = field(0.0, ge=0)
    mc_rollrate_k: float = field(1.0, ge=0.01, le=5)
    mc_pitchrate_p: float = field(0.15, ge=0, le=0.6)
    mc_pitchrate_i: float = field(0.2, ge=0)
    mc_pitchrate_d: float = field(0.003, ge=0, le=0.01)
    mc_pitchrate_ff: float = field(0.0, ge=0)
    mc_pitchrate_k: float = field(1.0, ge=0.01, le=5)
    mc_yawrate_p: float = field(0.2, ge=0, le=0.6)
    mc_yawrate_i: float = field(0.1, ge=0)
    mc_yawrate_d: float = field(0.0, ge=0)
    mc_yawrate_ff: float = field(0.0, ge=0)
    mc_yawrate_k: float = field(1.0, ge=0.01, le=5)
    mc_rr_int_lim: float = field(0.3, ge=0)
    mc_pr_int_lim: float = field(0.3, ge=0)
    mc_yr_int_lim: float = field(0.3, ge=0)
    mc_rollrate_max: float = field(220.0, ge=0, le=1800, doc="deg/s")
    mc_pitchrate_max: float = field(220.0, ge=0, le=1800, doc="deg/s")
    mc_yawrate_max: float = field(200.0, ge=0, le=1800, doc="deg/s")
    mc_yaw_tq_cutoff: float = field(2.0, ge=0, le=10, doc="yaw torque low-pass, Hz (0: off)")
    imu_gyro_cutoff: float = field(40.0, ge=0, le=1000, doc="gyro low-pass (second order), Hz (0: off)")
    imu_dgyro_cutoff: float = field(20.0, ge=0, le=1000, doc="angular acceleration (D term) low-pass (first order), "
                                    "Hz (0: off)")

    def rate_gains(self):
        """(P, I, D, FF) per axis (roll, pitch, yaw), K applied to P, I and D as MulticopterRateControl does."""
        out = []
        for ax in ("roll", "pitch", "yaw"):
            k = getattr(self, f"mc_{ax}rate_k")
            out.append((k * getattr(self, f"mc_{ax}rate_p"), k * getattr(self, f"mc_{ax}rate_i"),
                        k * getattr(self, f"mc_{ax}rate_d"), getattr(self, f"mc_{ax}rate_ff")))
        return tuple(out)

    @property
    def integrator_limits(self):
        return (self.mc_rr_int_lim, self.mc_pr_int_lim, self.mc_yr_int_lim)

    @property
    def rate_limits(self):
        return tuple(math.radians(v) for v in (self.mc_rollrate_max, self.mc_pitchrate_max, self.mc_yawrate_max))


PX4_PARAM_FIELDS = tuple(f.upper() for f in Px4InnerParams.__dataclass_fields__)


# ---------------------------------------------------------------------------- quaternions
def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def _dcm_z(q):
    """Third column of R(q): the body z axis in the world frame."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z)


def _quat_between(u, v):
    """The shortest rotation taking unit vector u to unit vector v (PX4's Quaternion(src, dst) constructor)."""
    cx, cy, cz = u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]
    dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    if dot < 0.0 and cx * cx + cy * cy + cz * cz < 1e-12:
        # opposite vectors: half a turn about any axis perpendicular to u
        ax = (0.0, -u[2], u[1]) if abs(u[0]) < 0.9 else (-u[2], 0.0, u[0])
        n = math.sqrt(portable.add_up(c * c for c in ax))
        return (0.0, ax[0] / n, ax[1] / n, ax[2] / n)
    w = dot + math.sqrt((u[0] ** 2 + u[1] ** 2 + u[2] ** 2) * (v[0] ** 2 + v[1] ** 2 + v[2] ** 2))
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


def _canonical(q):
    return q if q[0] > 0 or (q[0] == 0 and (q[1], q[2], q[3]) >= (0, 0, 0)) else (-q[0], -q[1], -q[2], -q[3])


def _rotate_inverse(q, v):
    """v (world) in the body frame of q."""
    w, x, y, z = q[0], -q[1], -q[2], -q[3]
    tx = 2 * (y * v[2] - z * v[1])
    ty = 2 * (z * v[0] - x * v[2])
    tz = 2 * (x * v[1] - y * v[0])
    return (v[0] + w * tx + (y * tz - z * ty), v[1] + w * ty + (z * tx - x * tz), v[2] + w * tz + (x * ty - y * tx))


# ---------------------------------------------------------------------------- attitude
class AttitudeControl:
    """Quaternion attitude P controller: :meth:`step` (q, q_sp, yaw-rate feed-forward) -> FRD body-rate set-point."""

    def __init__(self, params: Px4InnerParams):
        yw = min(max(params.mc_yaw_weight, 0.0), 1.0)
        self.yaw_weight = yw
        self.gain = (params.mc_roll_p, params.mc_pitch_p, params.mc_yaw_p / yw if yw > 1e-4 else params.mc_yaw_p)
        self.limits = params.rate_limits

    def step(self, q, qd, yawspeed_ff: float = 0.0):
        e_z = _dcm_z(q)
        e_z_d = _dcm_z(qd)
        qd_red = _quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
            # upside down: the reduced attitude is ill-defined; take the full one
            qd_red = qd
        else:
            qd_red = quat_mul(qd_red, q)          # the current attitude with its thrust axis turned onto e_z_d
        q_mix = _canonical(quat_mul(quat_conj(qd_red), qd))
        w0 = min(max(q_mix[0], -1.0), 1.0)
        w3 = min(max(q_mix[3], -1.0), 1.0)
        yw = self.yaw_weight
        qd_w = quat_mul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        qe = _canonical(quat_mul(quat_conj(q), qd_w))
        g, lim = self.gain, self.limits
        rate = [2 * qe[1] * g[0], 2 * qe[2] * g[1], 2 * qe[3] * g[2]]
        if yawspeed_ff:
            zb = _rotate_inverse(q, (0.0, 0.0, 1.0))   # the world z axis in body axes
            rate = [rate[i] + zb[i] * yawspeed_ff for i in range(3)]
        return (min(max(rate[0], -lim[0]), lim[0]), min(max(rate[1], -lim[1]), lim[1]),
                min(max(rate[2], -lim[2]), lim[2]))


# ---------------------------------------------------------------------------- filters
class LowPass2:
    """Second-order Butterworth low-pass at ``cutoff`` Hz sampled at ``rate`` Hz (bilinear with prewarp, direct
    form II), per axis: PX4's ``math::LowPassFilter2p``; off at cutoff 0 or at or above the Nyquist frequency."""

    def __init__(self, rate: float, cutoff: float, axes: int = 3):
        self.axes = axes
        self.enabled = 0 < cutoff < rate / 2
        if self.enabled:
            ohm = math.tan(math.pi * cutoff / rate)
            c = 1.0 + math.sqrt(2.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - math.sqrt(2.0) * ohm + ohm * ohm) / c
        self.d1 = [0.0] * axes
        self.d2 = [0.0] * axes

    def reset(self, values) -> None:
        """Settle at ``values`` (the output equals them at once)."""
        if self.enabled:
            dc = self.b0 + self.b1 + self.b2
            for i in range(self.axes):
                self.d1[i] = self.d2[i] = values[i] / dc

    def step(self, x):
        if not self.enabled:
            return tuple(x)
        out = []
        for i in range(self.axes):
            d0 = x[i] - self.d1[i] * self.a1 - self.d2[i] * self.a2
            out.append(d0 * self.b0 + self.d1[i] * self.b1 + self.d2[i] * self.b2)
            self.d2[i] = self.d1[i]
            self.d1[i] = d0
        return tuple(out)


class AlphaFilter:
    """First-order low-pass y += a (x - y), a = dt / (dt + 1 / (2 pi cutoff)) (PX4's ``AlphaFilter``); off at 0."""

    def __init__(self, rate: float, cutoff: float, axes: int = 3):
        dt = 1.0 / rate
        self.alpha = dt / (dt + 1.0 / (2 * math.pi * cutoff)) if cutoff > 0 else 1.0
        self.y = [0.0] * axes

    def reset(self, values) -> None:
        self.y = list(values)

    def step(self, x):
        a, y = self.alpha, self.y
        for i in range(len(y)):
            y[i] += a * (x[i] - y[i])
        return tuple(y)


# ---------------------------------------------------------------------------- rate
class RateControl:
    """Body-rate PID: :meth:`step` (rate set-point, filtered rate, filtered angular acceleration) -> normalized
    torque; :attr:`sat_pos` / :attr:`sat_neg` are the allocator's saturation per axis (anti-windup)."""

    def __init__(self, params: Px4InnerParams):
        self.gains = params.rate_gains()
        self.int_lim = params.integrator_limits
        self.integral = [0.0, 0.0, 0.0]
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def step(self, rate_sp, rate, accel, dt: float, landed: bool = False):
        out = []
        i400 = 1.0 / math.radians(400.0)
        for i in range(3):
            kp, ki, kd, kff = self.gains[i]
            e = rate_sp[i] - rate[i]
            out.append(kp * e + self.integral[i] - kd * accel[i] + kff * rate_sp[i])
            if not landed:
                if self.sat_pos[i]:
                    e = min(e, 0.0)
                if self.sat_neg[i]:
                    e = max(e, 0.0)
                f = e * i400
                v = self.integral[i] + max(0.0, 1.0 - f * f) * ki * e * dt
                if math.isfinite(v):
                    lim = self.int_lim[i]
                    self.integral[i] = min(max(v, -lim), lim)
        return tuple(out)


# ---------------------------------------------------------------------------- allocation
def pseudo_inverse(E) -> np.ndarray:
    """E^T (E E^T)^-1 of a full-row-rank E (rows <= columns), in the project's portable arithmetic (the same
    bits on every machine, :mod:`companion.control.portable`)."""
    E = np.asarray(E, float)
    return portable.matmul(E.T, portable.inv(portable.matmul(E, E.T)))


_YAW_MARGIN = 0.15      # ControlAllocationSequentialDesaturation's MINIMUM_YAW_MARGIN


class Allocator:
    """Normalized (roll, pitch, yaw torque) and collective thrust -> motor commands in [0, 1].

    ``effectiveness`` (4 x n: roll, pitch, yaw moment and thrust per rotor thrust, as
    :attr:`companion.airframe.Airframe.effectiveness`; the allocator's own idea of the airframe, PX4's
    CA_ROTORn_* parameters) is pseudo-inverted and each column normalized as ``ControlAllocationPseudoInverse``
    does: roll and pitch by the larger of sqrt(|column|^2 / (nonzero / 2)), yaw by its largest entry, thrust by
    the mean of its magnitudes.  Sequential desaturation with airmode off: thrust may only be reduced, then roll,
    then pitch are desaturated, yaw added last with a 15 % margin above full and desaturated on its own.
    """

    def __init__(self, effectiveness):
        E = np.asarray(effectiveness, float)      # rows roll, pitch, yaw, thrust
        self.n = E.shape[1]
        mix = pseudo_inverse(E)                   # n x 4
        scale = np.ones(4)
        nnz = lambda c: max(int(np.count_nonzero(np.abs(c) > 1e-3)), 1)  # noqa: E731
        rp = max(math.sqrt(portable.dot(mix[:, j], mix[:, j]) / (nnz(mix[:, j]) / 2)) for j in (0, 1))
        scale[0] = scale[1] = rp
        scale[2] = float(mix[:, 2].max())
        scale[3] = portable.add_up(np.abs(mix[:, 3]).tolist()) / nnz(mix[:, 3])   # in order (np's is pairwise)
        mix = mix / scale
        mix[np.abs(mix) < 1e-3] = 0.0
        self.mix = mix
        self.scale = scale
        self._rows = [E[j].tolist() for j in range(3)]
        self._scale = scale[:3].tolist()
        self._cols = [mix[:, j].tolist() for j in range(4)]
        self._neg_thrust = [-c for c in self._cols[3]]
        self.sat_pos = [False] * 3
        self.sat_neg = [False] * 3

    @staticmethod
    def _gain(v, u, hi: float) -> float:
        k_min = k_max = 0.0
        for vi, ui in zip(v, u):
            if abs(vi) < 0.2:
                continue
            if ui < 0.0:
                k = -ui / vi
                k_min, k_max = min(k_min, k), max(k_max, k)
            if ui > hi:
                k = (hi - ui) / vi
                k_min, k_max = min(k_min, k), max(k_max, k)
        return k_min + k_max

    def _desaturate(self, u, v, increase_only: bool = False, hi: float = 1.0):
        if min(u) >= 0.0 and max(u) <= hi:
            return u                    # nothing saturated: the gain would be 0
        k = self._gain(v, u, hi)
        if increase_only and k < 0:
            return u
        u = [ui + k * vi for ui, vi in zip(u, v)]
        k = 0.5 * self._gain(v, u, hi)
        if increase_only and k < 0:
            return u
        return [ui + k * vi for ui, vi in zip(u, v)]

    def allocate(self, torque, thrust: float):
        """Motor commands for normalized ``torque`` (roll, pitch, yaw) and ``thrust``; sets the saturation flags."""
        cr, cp, cy, ct = self._cols
        tr, tp, ty = torque
        u = [cr[i] * tr + cp[i] * tp + ct[i] * thrust for i in range(self.n)]
        u = self._desaturate(u, self._neg_thrust, increase_only=True)     # thrust may only be reduced
        u = self._desaturate(u, cr)
        u = self._desaturate(u, cp)
        u = [u[i] + cy[i] * ty for i in range(self.n)]
        u = self._desaturate(u, cy, hi=1.0 + _YAW_MARGIN)
        u = self._desaturate(u, self._neg_thrust, increase_only=True)
        u = [0.0 if v < 0.0 else 1.0 if v > 1.0 else v for v in u]
        for j, got in enumerate(self.achieved(u)):
            self.sat_pos[j] = torque[j] - got > 1e-4
            self.sat_neg[j] = torque[j] - got < -1e-4
        return u

    def achieved(self, u) -> list[float]:
        """The normalized (roll, pitch, yaw) torque motor commands ``u`` give (PX4's allocated control)."""
        out = []
        for row, sc in zip(self._rows, self._scale):
            got = 0.0
            for i in range(self.n):
                got += row[i] * u[i]
            out.append(got * sc)
        return out


# ---------------------------------------------------------------------------- the inner loops together
class InnerLoops:
    """Attitude P, gyro filters, rate PID, yaw-torque filter and allocation at ``rate`` Hz, as PX4 chains them
    (EKF2 attitude -> mc_att_control -> vehicle_angular_velocity -> mc_rate_control -> control_allocator).

    :meth:`step` takes the attitude q and the FRD gyro rates of this tick, the attitude set-point q_sp, the
    normalized collective thrust and a yaw-rate feed-forward, and gives the motor commands.
    """

    def __init__(self, params: Px4InnerParams, effectiveness, rate: float):
        self.params = params
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.att = AttitudeControl(params)
        self.ctl = RateControl(params)
        self.alloc = Allocator(effectiveness)
        self._filters(params)
        self._prev = None
        self.rate_sp = (0.0, 0.0, 0.0)
        self.torque = (0.0, 0.0, 0.0)

    def set_params(self, params: Px4InnerParams) -> None:
        """New gains and limits, the integrators and filter states kept (PX4's modules on a parameter update)."""
        integral = list(self.ctl.integral)
        self.params = params
        self.att = AttitudeControl(params)
        self.ctl = RateControl(params)
        self.ctl.integral = integral
        if (params.imu_gyro_cutoff, params.imu_dgyro_cutoff, params.mc_yaw_tq_cutoff) != self._cutoffs:
            self._filters(params)
            self.reset(self._prev or (0.0, 0.0, 0.0))
            self.ctl.integral = integral

    def _filters(self, params: Px4InnerParams) -> None:
        self.gyro_lp = LowPass2(self.rate, params.imu_gyro_cutoff)
        self.accel_lp = AlphaFilter(self.rate, params.imu_dgyro_cutoff)
        self.yaw_lp = AlphaFilter(self.rate, params.mc_yaw_tq_cutoff, axes=1)
        self._cutoffs = (params.imu_gyro_cutoff, params.imu_dgyro_cutoff, params.mc_yaw_tq_cutoff)

    def reset(self, gyro=(0.0, 0.0, 0.0)) -> None:
        """Filters settled at ``gyro``, integrators empty (PX4 resets them on arming)."""
        self.ctl.reset()
        self.gyro_lp.reset(gyro)
        self.accel_lp.reset((0.0, 0.0, 0.0))
        self.yaw_lp.reset((0.0,))
        self._prev = tuple(gyro)

    def step(self, q, gyro, q_sp, thrust: float, yawspeed_ff: float = 0.0, landed: bool = False,
             rate_sp=None):
        """Motor commands; ``rate_sp`` given (a body-rate set-point) skips the attitude controller."""
        w = self.gyro_lp.step(gyro)
        prev = self._prev if self._prev is not None else w
        r = self.rate
        acc = self.accel_lp.step(((w[0] - prev[0]) * r, (w[1] - prev[1]) * r, (w[2] - prev[2]) * r))
        self._prev = w
        if rate_sp is None:
            rate_sp = self.att.step(q, q_sp, yawspeed_ff)
        self.rate_sp = rate_sp
        ctl = self.ctl
        ctl.sat_pos, ctl.sat_neg = self.alloc.sat_pos, self.alloc.sat_neg
        tr, tp, ty = ctl.step(rate_sp, w, acc, self.dt, landed)
        (ty,) = self.yaw_lp.step((ty,))
        self.torque = (tr, tp, ty)
        return self.alloc.allocate(self.torque, thrust)
