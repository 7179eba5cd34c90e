"""The SITL vehicle's flight logic: PX4's commander, offboard rules and attitude loop, without I/O.

One control period T (DESIGN.md sections 4 and 8), in the order of the
in-process runner :mod:`companion.experiment`:

1. :meth:`Vehicle.begin_period` latches the arming state and mode that the
   period flies with, samples the measurement noise and forms the measured
   outputs at time t (these feed ODOMETRY and the attitude loop alike);
2. the wire publishes the state for t; the companion's position loop,
   eq. (3)-(6), answers with a SET_ATTITUDE_TARGET (:meth:`on_setpoint`);
3. :meth:`Vehicle.step` runs the attitude loop (ADRC-GPC, ADRC or PID,
   parameter ATT_CTRL) on the set-point and the measured attitude, then
   integrates eq. (1)-(2) to t + T.

Commands change the reported state at once (the ACK says so) but take
effect on the physics at the next period boundary, so a lockstep run does
not depend on when, within a period, a command arrived.

PX4 behaviour emulated (reference/px4-mavlink-brief.md sections 1-3, 9):
mode changes are accepted while disarmed; arming into OFFBOARD needs an
offboard signal newer than COM_OF_LOSS_T; while armed, OFFBOARD needs one
too.  Offboard loss (simulation time) holds for COM_FAIL_ACT_T, then runs
COM_OBL_RC_ACT; takeoff, land, return and hold are flown by the built-in
position loop (:class:`companion.control.cascade.PositionController`, the
paper's position parameters).  The manual modes (no RC here: centred sticks)
hold position.

Frames: the physics and the laws use the paper frame (NWU, eq. (1));
everything on the wire is NED/FRD via :mod:`mavlink_defs.frames`.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from companion.control.cascade import AttitudeController, PositionController, ThrustLimits
from companion.control.params import ControllerParams
from mavlink_defs import frames
from mavlink_defs.px4 import AutoSubMode, MainMode, FORCE_MAGIC
from sim_bridge.config import VehicleConfig
from sim_bridge.dynamics import MeasurementNoise, QuadrotorDynamics
from sim_bridge.params import ATT_CTRL_KINDS, ParamStore

__all__ = ["Vehicle", "Event", "MAV_STATE", "LANDED", "RESULT", "SEVERITY"]

MAV_STATE = {"UNINIT": 0, "STANDBY": 3, "ACTIVE": 4, "CRITICAL": 5, "EMERGENCY": 6, "FLIGHT_TERMINATION": 8}
LANDED = {"UNDEFINED": 0, "ON_GROUND": 1, "IN_AIR": 2, "TAKEOFF": 3, "LANDING": 4}
RESULT = {"ACCEPTED": 0, "TEMPORARILY_REJECTED": 1, "DENIED": 2, "UNSUPPORTED": 3, "FAILED": 4}
SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4, "NOTICE": 5, "INFO": 6}

# Flight behaviour of each (main, sub) mode.
_HOLD, _LAND, _TAKEOFF, _RTL, _OFFBOARD, _TERMINATE = "hold", "land", "takeoff", "rtl", "offboard", "terminate"
_SETTABLE_AUTO = {int(AutoSubMode.LOITER): _HOLD, int(AutoSubMode.MISSION): _HOLD, int(AutoSubMode.RTL): _RTL,
                  int(AutoSubMode.TAKEOFF): _TAKEOFF, int(AutoSubMode.LAND): _LAND}
_MANUAL_MODES = (MainMode.MANUAL, MainMode.ALTCTL, MainMode.POSCTL, MainMode.ACRO, MainMode.STABILIZED)

# COM_OBL_RC_ACT -> (main, sub)
_FAILSAFE_ACTIONS = {
    0: (MainMode.POSCTL, 0, "position hold"), 1: (MainMode.ALTCTL, 0, "altitude hold"),
    2: (MainMode.STABILIZED, 0, "stabilized hold"), 3: (MainMode.AUTO, AutoSubMode.RTL, "return"),
    4: (MainMode.AUTO, AutoSubMode.LAND, "land"), 5: (MainMode.AUTO, AutoSubMode.LOITER, "hold"),
    6: (MainMode.TERMINATION, 0, "terminate"), 7: (None, 0, "disarm"),
}


@dataclass(frozen=True)
class Event:
    """A STATUSTEXT to send on every link."""

    severity: int
    text: str


def _behaviour(main: int, sub: int) -> str:
    if main == MainMode.OFFBOARD:
        return _OFFBOARD
    if main == MainMode.AUTO:
        return _SETTABLE_AUTO.get(sub, _HOLD)
    if main == MainMode.TERMINATION:
        return _TERMINATE
    return _HOLD


class Vehicle:
    """State, commander rules, attitude loop and physics of one vehicle (sans I/O)."""

    def __init__(self, cfg: VehicleConfig, control: ControllerParams | None = None, sysid: int = 1, compid: int = 1):
        control = control or ControllerParams()
        self.cfg = cfg
        self.control = control
        self.sysid, self.compid = int(sysid), int(compid)
        self.T = float(control.T)
        self.T_us = int(round(self.T * 1e6))
        if self.T_us % 1000:
            from companion.control.schema import ConfigError
            raise ConfigError("", "T", f"value {self.T} is not a whole number of milliseconds; setpoints are "
                              "matched to their state by time_boot_ms (ms)")
        cond = cfg.conditions
        steps = self.T / cond.physics_dt
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            from companion.control.schema import ConfigError
            raise ConfigError("", "conditions.physics_dt", f"value {cond.physics_dt} does not divide the control period "
                              f"T={self.T}; allowed: T / physics_dt a whole number")
        self.prof = cfg.profile
        self.g = cond.vehicle.g
        self.params = ParamStore(control.attitude, overrides=cfg.params, persist_path=cfg.param_file,
                                 where="config params", T=float(control.T))
        self.dyn = QuadrotorDynamics(cond.vehicle, cond.perturbation, cond.disturbance, cond.physics_dt,
                                     voltage_limits=self.prof.voltage_limits,
                                     ground_z=0.0 if self.prof.ground else None)
        self.dyn.reset(cond.initial_position, cond.initial_attitude)
        self.noise = MeasurementNoise(cond.noise, [cond.seed, 0])   # disarmed periods; a flight re-seeds
        self._flights = 0
        self.att = AttitudeController(self.params.attitude_params(), self.T)
        self.att.reset(*cond.initial_attitude)
        self._att_dirty = False
        self.pos: PositionController | None = None
        self.t_us = 0
        # Reported state (changes at once) and latched state (what the physics flies this period).
        self.armed = False
        self.main, self.sub = int(MainMode.AUTO), int(AutoSubMode.LOITER)
        self._l_armed = False
        self._l_mode = (self.main, self.sub)
        self.terminated = False
        # Offboard set-point (paper frame) and signal.
        self.sp = None          # (phi_d, theta_d, psi_d, U1)
        self.sp_q = (1.0, 0.0, 0.0, 0.0)
        self.sp_thrust = 0.0
        self.sp_stamp_ms = -1
        self.sp_time_us = None  # sim time of the last offboard signal
        self.setpoints = 0
        # Failsafe.
        self.failsafe = None    # None | "hold" | "action"
        self._fs_t0 = 0
        # Landing / takeoff.
        self.landed = bool(self.prof.ground and self.dyn.s[2] <= 1e-9)
        self._landed_since = 0
        self.took_off = False
        self._arm_t_us = 0
        self._auto = None       # auto-flight reference state
        self.events: list[Event] = []
        self.rx_rejected: Counter = Counter()   # the link layer's gate counts (SYS_STATUS errors_*)
        self.meas = (0.0,) * 6
        # Called with (time_usec, true state) once per armed control period, if set (ground-truth record).
        self.truth_sink = None
        self.att_ref = (0.0, 0.0, 0.0, 0.0)   # (phi_d, theta_d, psi_d, U1) tracked last period
        self.commanded = (0.0, 0.0, 0.0, 0.0)
        self.reset_counter = 0   # ODOMETRY.reset_counter: +1 whenever the state is reset (paper profile, arming)
        self._period = 0
        self._pub = (None, None)

    # ------------------------------------------------------------------ helpers
    @property
    def hover(self) -> float:
        return self.params.get("MPC_THR_HOVER")

    @property
    def u1_max(self) -> float:
        return self.g / self.hover

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    def event(self, text: str, severity: str = "INFO") -> None:
        self.events.append(Event(SEVERITY[severity], text[:50]))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    @property
    def behaviour(self) -> str:
        return _behaviour(self.main, self.sub)

    def system_status(self) -> int:
        if self.terminated or self.main == MainMode.TERMINATION:
            return MAV_STATE["FLIGHT_TERMINATION"]
        if not self.armed:
            return MAV_STATE["STANDBY"]
        return MAV_STATE["CRITICAL"] if self.failsafe else MAV_STATE["ACTIVE"]

    def landed_state(self) -> int:
        if not self.prof.ground:
            if not self.armed and self.prof.freeze_disarmed:
                return LANDED["ON_GROUND"]
            return LANDED["IN_AIR"] if self.armed else LANDED["ON_GROUND"]
        if self.landed:
            if self.armed and self.behaviour == _TAKEOFF:
                return LANDED["TAKEOFF"]
            return LANDED["ON_GROUND"]
        if self.armed and self.behaviour == _TAKEOFF:
            return LANDED["TAKEOFF"]
        if self.armed and self.behaviour == _LAND:
            return LANDED["LANDING"]
        return LANDED["IN_AIR"]

    def offboard_signal_ok(self) -> bool:
        if self.sp_time_us is None:
            return False
        return (self.t_us - self.sp_time_us) <= self.params.get("COM_OF_LOSS_T") * 1e6 + 1e-6

    # ------------------------------------------------------------------ offboard set-points
    def on_setpoint(self, msg) -> None:
        """An accepted SET_ATTITUDE_TARGET (the gate has checked target, finiteness, q and thrust)."""
        mask = msg.type_mask
        if mask & 32:
            thrust = -thrust_body_z(msg)
        else:
            thrust = float(msg.thrust)
        q = tuple(float(c) for c in msg.q)
        phi, theta, psi = frames.ned_quaternion_to_paper_euler(q)
        self.sp_q = q
        self.sp_thrust = thrust
        self.sp = (phi, theta, psi, frames.normalized_to_thrust(thrust, self.hover, self.g))
        self.sp_stamp_ms = int(msg.time_boot_ms)
        self.sp_time_us = self.t_us
        self.setpoints += 1

    # ------------------------------------------------------------------ commands
    def command(self, cmd: int, p: tuple) -> int:
        """Handle a flight command (COMMAND_LONG/INT ``cmd``, params p[0..6]); returns the MAV_RESULT.

        Message requests and intervals are the link's business (:mod:`sim_bridge.server`).
        """
        if cmd == 400:
            return self._cmd_arm(p)
        if cmd == 176:
            return self._cmd_set_mode(p[0], p[1], p[2])
        if cmd == 22:  # NAV_TAKEOFF: param7 altitude AMSL (NaN: MIS_TAKEOFF_ALT)
            alt = p[6]
            target = None
            if math.isfinite(alt):
                target = alt - self.cfg.home.alt
            self._set_mode(MainMode.AUTO, AutoSubMode.TAKEOFF, takeoff_alt=target)
            return RESULT["ACCEPTED"]
        if cmd == 21:
            self._set_mode(MainMode.AUTO, AutoSubMode.LAND)
            return RESULT["ACCEPTED"]
        if cmd == 20:
            self._set_mode(MainMode.AUTO, AutoSubMode.RTL)
            return RESULT["ACCEPTED"]
        if cmd == 17:  # NAV_LOITER_UNLIM
            self._set_mode(MainMode.AUTO, AutoSubMode.LOITER)
            return RESULT["ACCEPTED"]
        return RESULT["UNSUPPORTED"]

    def _cmd_arm(self, p) -> int:
        arm, force = p[0], p[1]
        forced = (force == FORCE_MAGIC)
        if arm == 1.0:
            if self.armed:
                return RESULT["ACCEPTED"]
            if not forced:
                why = self.arming_blocker()
                if why:
                    self.event(f"Arming denied: {why}", "CRITICAL")
                    return RESULT["TEMPORARILY_REJECTED"]
            self.armed = True
            self._arm_t_us = self.t_us
            self.took_off = False
            self.terminated = False
            self.event("Armed" + (" (forced)" if forced else ""), "INFO")
            return RESULT["ACCEPTED"]
        if arm == 0.0:
            if not self.armed:
                return RESULT["ACCEPTED"]
            if not forced and self.prof.ground and not self.landed and not self.terminated:
                self.event("Disarming denied: not landed", "CRITICAL")
                return RESULT["TEMPORARILY_REJECTED"]
            self._disarm("Disarmed" + (" (forced)" if forced else ""))
            return RESULT["ACCEPTED"]
        self.event("Unsupported ARM_DISARM param", "ERROR")
        return RESULT["UNSUPPORTED"]

    def arming_blocker(self) -> str | None:
        if self.main == MainMode.OFFBOARD and not self.offboard_signal_ok():
            return "no offboard signal"
        if self.main == MainMode.TERMINATION:
            return "flight terminated"
        if self.main == MainMode.AUTO and self.sub == AutoSubMode.LAND:
            return "land mode"
        return None

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = None
        self.event(text, "INFO")

    def _cmd_set_mode(self, base, main, sub) -> int:
        if not (math.isfinite(base) and math.isfinite(main) and math.isfinite(sub)):
            return RESULT["DENIED"]
        if not (int(base) & 1):
            return RESULT["DENIED"]   # only custom (PX4) modes are supported
        main, sub = int(main), int(sub)
        return self.request_mode(main, sub)

    def request_mode(self, main: int, sub: int) -> int:
        """PX4 v1.14+ mode-change rules; returns the MAV_RESULT."""
        valid_main = {int(m) for m in MainMode}
        if main not in valid_main or main in (MainMode.RATTITUDE, MainMode.SIMPLE):
            return RESULT["ACCEPTED"]  # PX4: an unknown main mode leaves the state unchanged
        if main == MainMode.AUTO:
            if sub == 0:
                sub = int(AutoSubMode.MISSION)
            if sub not in _SETTABLE_AUTO:
                self.event("Unsupported auto mode", "WARNING")
                return RESULT["TEMPORARILY_REJECTED"]
        else:
            sub = 0
        if main == MainMode.OFFBOARD and self.armed and not self.offboard_signal_ok():
            self.event("Switching to Offboard is currently not available", "CRITICAL")
            return RESULT["TEMPORARILY_REJECTED"]
        self._set_mode(main, sub)
        return RESULT["ACCEPTED"]

    def _set_mode(self, main, sub, takeoff_alt=None, failsafe: bool = False) -> None:
        """Change the reported mode; a change that is not the failsafe's own ends the failsafe."""
        self.main, self.sub = int(main), int(sub)
        if not failsafe:
            self.failsafe = None
        self._takeoff_alt = takeoff_alt
        if self.main == MainMode.TERMINATION:
            self.terminated = True

    def _diverged(self) -> None:
        """The control loops commanded a non-finite or absurd input: terminate the flight, as PX4 would."""
        self.event("Control loop diverged: flight termination", "CRITICAL")
        self._set_mode(MainMode.TERMINATION, 0)
        self._att_dirty = True          # rebuild the attitude law from scratch before any later flight
        self.commanded = (0.0, 0.0, 0.0, 0.0)
        try:
            self.dyn.advance(self.commanded, self.T)
        except ValueError:
            pass                        # the state itself is no longer finite: leave it where it is

    # ------------------------------------------------------------------ parameters
    def set_param(self, name: str, value: float) -> str | None:
        if name == "MPC_THR_HOVER" and self.armed:
            # It scales the thrust set-points (U1_max = g / MPC_THR_HOVER); a change in flight would make
            # the companion's and the vehicle's thrust disagree.
            return "MPC_THR_HOVER cannot change while armed"
        err = self.params.set(name, value)
        if err is None and self.params.persist_error:
            self.event(self.params.persist_error, "WARNING")
        if err is None and name.startswith("ATT_"):
            self._att_dirty = True
        return err

    def controller_kind(self) -> str:
        return ATT_CTRL_KINDS[int(self.params.get("ATT_CTRL"))]

    # ------------------------------------------------------------------ the period
    def begin_period(self) -> None:
        """Latch arming and mode for the period at t, and form the measurement at t."""
        dyn = self.dyn
        mode = (self.main, self.sub)
        if self.armed != self._l_armed:
            if self.armed:
                self._on_arm_latched()
            else:
                self._on_disarm_latched()
            self._l_armed = self.armed
            self._l_mode = None
        if self._att_dirty:
            self._att_dirty = False
            self.att = AttitudeController(self.params.attitude_params(), self.T)
            self.att.reset(*dyn.s[3:6])
        s = dyn.s
        nz = self.noise.sample()
        self.meas = (s[0] + nz[0], s[1] + nz[1], s[2] + nz[2], s[3] + nz[3], s[4] + nz[4], s[5] + nz[5])
        if self.truth_sink is not None and self._l_armed:
            self.truth_sink(self.t_us, s)
        self._period += 1
        if mode != self._l_mode:
            self._l_mode = mode
            if self._l_armed:
                self._enter_behaviour(_behaviour(*mode))

    def _on_arm_latched(self) -> None:
        cond = self.cfg.conditions
        # Each flight draws its noise from its own seeded stream, so a run does not depend on how long the
        # vehicle freewheeled before it: the first flight uses ``seed`` itself (as the in-process runner).
        self._flights += 1
        self.noise = MeasurementNoise(cond.noise, cond.seed if self._flights == 1 else [cond.seed, self._flights])
        if self.prof.freeze_disarmed:
            # The experiment starts here: the configured initial state at rest, disturbance time 0.
            self.dyn.reset(cond.initial_position, cond.initial_attitude, t=0.0)
            self.att.reset(*cond.initial_attitude)
            self.reset_counter = (self.reset_counter + 1) & 0xFF
        else:
            self.att.reset(*self.dyn.s[3:6])
        self._arm_t_us = self.t_us

    def _on_disarm_latched(self) -> None:
        if self.prof.freeze_disarmed:
            self.dyn.reset(self.cfg.conditions.initial_position, self.cfg.conditions.initial_attitude, t=0.0)
        self._auto = None

    def _enter_behaviour(self, b: str) -> None:
        """Set up the built-in position loop when an auto/hold behaviour starts (at the measured state)."""
        if b in (_OFFBOARD, _TERMINATE):
            self._auto = None
            return
        if self.pos is None:
            lim = ThrustLimits(u1_min=None if self.prof.reverse_thrust else 0.0, u1_max=self.u1_max,
                               tilt_max=self.prof.tilt_max)
            self.pos = PositionController(self.control.position, self.T, limits=lim, gravity=self.g)
        tgt_alt = None
        if b == _TAKEOFF:
            alt = getattr(self, "_takeoff_alt", None)
            tgt_alt = self.params.get("MIS_TAKEOFF_ALT") if alt is None else alt
        if self._auto is None:
            # From offboard or from the ground: start the loop at the measured state.
            x, y, z, _, _, psi = self.meas
            self.pos.reset(x, y, z)
            self._auto = {"kind": b, "x": x, "y": y, "z": z, "psi": psi, "alt": tgt_alt}
        else:
            # Between auto behaviours: keep the loop and its current reference (bumpless).
            self._auto = dict(self._auto, kind=b, alt=tgt_alt if tgt_alt is not None else self._auto["alt"])

    def _auto_reference(self):
        """(phi_d, theta_d, psi_d, U1) from the built-in position loop for the current behaviour."""
        a = self._auto
        T = self.T
        kind = a["kind"]
        if kind == _TAKEOFF:
            a["z"] = min(a["z"] + self.params.get("MPC_TKO_SPEED") * T, a["alt"])
        elif kind == _LAND:
            floor = -math.inf if self.prof.ground else 0.0
            a["z"] = max(a["z"] - self.params.get("MPC_LAND_SPEED") * T, floor)
        elif kind == _RTL:
            dx, dy = -a["x"], -a["y"]
            d = math.hypot(dx, dy)
            v = self.params.get("MPC_XY_CRUISE") * T
            if d <= v:
                a["x"], a["y"] = 0.0, 0.0
            else:
                a["x"] += dx / d * v
                a["y"] += dy / d * v
        m = self.meas
        U1, phi_d, theta_d = self.pos.step((a["x"], a["y"], a["z"]), (m[0], m[1], m[2], m[5]))
        return phi_d, theta_d, a["psi"], U1

    def step(self) -> None:
        """Attitude loop on the latched set-point, then integrate eq. (1) over T."""
        dyn = self.dyn
        if self._l_armed and not self.terminated:
            b = _behaviour(*self._l_mode) if self._l_mode else _HOLD
            if b == _OFFBOARD:
                if self.sp is None:
                    ref = (0.0, 0.0, self.meas[5], 0.0)
                else:
                    # The quaternion fixes yaw modulo 2 pi: take the turn closest to the measured yaw.
                    phi_d, theta_d, psi_d, U1 = self.sp
                    ref = (phi_d, theta_d, frames.wrap_near(psi_d, self.meas[5]), U1)
            elif self._auto is not None:
                ref = self._auto_reference()
            else:
                ref = (0.0, 0.0, self.meas[5], 0.0)
            phi_d, theta_d, psi_d, U1 = ref
            tilt = self.prof.tilt_max
            if tilt is not None:
                phi_d = min(max(phi_d, -tilt), tilt)
                theta_d = min(max(theta_d, -tilt), tilt)
            m = self.meas
            U2, U3, U4 = self.att.step((phi_d, theta_d, psi_d), (m[3], m[4], m[5]))
            self.att_ref = (phi_d, theta_d, psi_d, U1)
            self.commanded = (U1, U2, U3, U4)
            try:
                dyn.advance(self.commanded, self.T)
            except ValueError:
                self._diverged()
            else:
                if self.prof.voltage_limits is not None:
                    _, a2, a3, a4 = dyn.nominal_inputs_from_voltages()
                    self.att.applied(a2, a3, a4)
        elif self._l_armed or not self.prof.freeze_disarmed:
            self.commanded = (0.0, 0.0, 0.0, 0.0)
            dyn.advance(self.commanded, self.T)
        self.t_us += self.T_us
        self._after_step()

    # ------------------------------------------------------------------ after each period
    def _after_step(self) -> None:
        t = self.t_us
        if self.prof.ground:
            s = self.dyn.s
            on = self.dyn.on_ground or (s[2] <= 0.02 and abs(s[8]) < 0.2)
            if self.landed:
                if s[2] > 0.1:
                    self.landed = False
                    if self.armed:
                        self.took_off = True
            elif on and abs(s[8]) < 0.3:
                self.landed = True
                self._landed_since = t
                if self.armed:
                    self.event("Landing detected", "INFO")
        elif self.armed and self.behaviour == _LAND and self._auto is not None and self._l_armed:
            # No ground in this profile: "landed" at the home altitude once the descent has stopped.
            if self.dyn.s[2] <= 0.02 and abs(self.dyn.s[8]) < 0.2:
                if not self.landed:
                    self.landed = True
                    self._landed_since = t
                    self.event("Landing detected", "INFO")
            else:
                self.landed = False
        if not self.armed:
            return
        # Takeoff complete -> hold (PX4 switches to AUTO_LOITER).
        if self._auto is not None and self._auto["kind"] == _TAKEOFF and self.main == MainMode.AUTO \
                and self.sub == AutoSubMode.TAKEOFF and self.dyn.s[2] >= self._auto["alt"] - 0.15:
            self._set_mode(MainMode.AUTO, AutoSubMode.LOITER)
            self.event("Takeoff complete", "INFO")
        # RTL reached home -> land.
        if self._auto is not None and self._auto["kind"] == _RTL and self.main == MainMode.AUTO \
                and self.sub == AutoSubMode.RTL and math.hypot(self.dyn.s[0], self.dyn.s[1]) < 0.3:
            self._set_mode(MainMode.AUTO, AutoSubMode.LAND)
        # Auto-disarm.
        if self.landed and (self.prof.ground or self.behaviour == _LAND):
            dl = self.params.get("COM_DISARM_LAND")
            pre = self.params.get("COM_DISARM_PRFLT")
            since = (t - self._landed_since) / 1e6
            if self.took_off or not self.prof.ground:
                if dl >= 0 and since >= dl:
                    self._disarm("Disarmed by auto disarm on land")
                    return
            elif pre > 0 and (t - self._arm_t_us) / 1e6 >= pre and since >= 0:
                self._disarm("Disarmed by auto preflight disarming")
                return
        # Offboard loss (simulation time).
        if self.main == MainMode.OFFBOARD and not self.offboard_signal_ok():
            self._set_mode(MainMode.AUTO, AutoSubMode.LOITER, failsafe=True)
            self.failsafe = "hold"
            self._fs_t0 = t
            self.event("Failsafe activated: no offboard signal, holding", "CRITICAL")
        elif self.failsafe == "hold":
            if self.offboard_signal_ok() and self.sp_time_us is not None and self.sp_time_us > self._fs_t0:
                self.failsafe = None
                self._set_mode(MainMode.OFFBOARD, 0)
                self.event("Failsafe cleared: offboard signal back", "INFO")
            elif (t - self._fs_t0) / 1e6 >= self.params.get("COM_FAIL_ACT_T"):
                act = int(self.params.get("COM_OBL_RC_ACT"))
                main, sub, name = _FAILSAFE_ACTIONS.get(act, _FAILSAFE_ACTIONS[0])
                self.failsafe = "action"
                self.event(f"Failsafe: offboard lost, {name}", "CRITICAL")
                if main is None:
                    self._disarm("Disarmed by failsafe")
                    return
                self._set_mode(main, sub, failsafe=True)

    # ------------------------------------------------------------------ state for telemetry
    def published_state(self):
        """Measured (estimate) state in NED/FRD: position, quaternion, NED velocity, FRD rates, NED Euler angles."""
        if self._pub[0] == self._period:
            return self._pub[1]
        out = self._ned_state(self.meas)
        self._pub = (self._period, out)
        return out

    def true_state(self):
        """The same for the true pose (ground truth, no noise)."""
        return self._ned_state(self.dyn.s)

    def _ned_state(self, pose):
        """(pos, q, vel, rates, euler) in NED/FRD for paper-frame ``pose`` (x, y, z, phi, theta, psi);
        velocity and rates are the true ones (the estimate's noise is on the pose only)."""
        s = self.dyn.s
        roll, pitch, yaw = frames.paper_euler_to_ned_euler(pose[3], pose[4], pose[5])
        return (frames.paper_to_ned(pose[0:3]), frames.euler_to_quaternion(roll, pitch, yaw),
                frames.paper_to_ned(s[6:9]), frames.paper_rates_to_frd_body_rates(s[3], s[4], s[9], s[10], s[11]),
                (roll, pitch, yaw))

    def attitude_target_ned(self):
        """(q, thrust) of what the attitude loop tracks, NED, thrust normalized (a norm: >= 0)."""
        phi_d, theta_d, psi_d, U1 = self.att_ref
        q = frames.paper_euler_to_ned_quaternion(phi_d, theta_d, psi_d)
        return q, abs(frames.thrust_to_normalized(U1, self.hover, self.g))


def thrust_body_z(msg) -> float:
    """thrust_body[2] of a SET_ATTITUDE_TARGET (MAVLink 2 extension; not in the binding's fields)."""
    import struct
    buf = bytes(msg.get_msgbuf())
    signed = 13 if (len(buf) > 2 and buf[0] == 0xFD and buf[2] & 1) else 0
    payload = buf[10:len(buf) - 2 - signed] if buf[0] == 0xFD else buf[6:len(buf) - 2]
    payload = payload + bytes(max(0, 51 - len(payload)))
    return struct.unpack_from("<f", payload, 47)[0]
