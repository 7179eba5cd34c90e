"""The SITL vehicle without I/O: the PX4 rules composed with the physics, the noise and the attitude loop.

One control period T (docs/architecture.md), in the order of the in-process runner
:mod:`sim_bridge.experiment`:

1. :meth:`Vehicle.begin_period` latches the arming state and mode that the period flies with,
   samples the measurement noise and forms the measured outputs at time t (these feed ODOMETRY
   and the attitude loop alike);
2. the wire publishes the state for t; the companion's position loop, eq. (3)-(6), answers with
   a SET_ATTITUDE_TARGET (:meth:`Vehicle.on_setpoint`), or another offboard client with body
   rates or a SET_POSITION_TARGET_LOCAL_NED (:meth:`Vehicle.on_position_target`, :mod:`.offboard`);
3. :meth:`Vehicle.step` runs the attitude loop (ADRC-GPC, ADRC or PID, parameter ATT_CTRL) on the
   set-point, or on the reference of the navigator, the mission (:mod:`.mission`) or a position
   set-point through the built-in position loop (the paper's, eq. (3)-(6)), and the measured
   attitude, integrates eq. (1)-(2) to t + T (on a rotor airframe, :mod:`sim_bridge.rotorcraft`; with
   ``inner_loop: px4`` PX4's own attitude and rate loops run inside the period instead of ATT_CTRL's law),
   then runs the land detector, the navigator's
   completions, auto-disarm and the offboard-loss failsafe on the state at t + T.

Commands change the reported :class:`.commander.Status` at once (the ACK says so) but take effect
on the physics at the next period boundary, so a lockstep run does not depend on when, within a
period, a command arrived.  The rules are :mod:`.commander`, :mod:`.failsafe`,
:mod:`.land_detector` and :mod:`.navigator`.

Frames: the physics and the laws use the paper frame (NWU, eq. (1)); everything on the wire is
NED/FRD via :mod:`mavlink_defs.frames`.
"""
from __future__ import annotations

import functools
import math
import struct
import threading
from collections import Counter
from dataclasses import replace

import numpy as np

from mavlink_defs import adrc_sitl as mavlink

from companion.airframe import load_airframe
from companion.control.cascade import AttitudeController, PositionController, ThrustLimits
from companion.control.px4 import InnerLoops
from companion.control.params import ControllerParams
from companion.control.shaping import ReferenceShaper, VelocityRamp
from mavlink_defs import dialect, frames
from mavlink_defs.px4 import ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET, AutoSubMode, MainMode
from sim_bridge.conditions import check_control_period
from sim_bridge.config import VehicleConfig
from sim_bridge.dynamics import MeasurementNoise, QuadrotorDynamics, held_sampler, noise_hold, voltages_from_inputs
from sim_bridge.params import AIRFRAME_PARAMS, ATT_CTRL_KINDS, PX4_INNER_PARAMS, SYNC_DESIGN_MAX, ParamStore
from sim_bridge.rotorcraft import RotorcraftDynamics, fly_inner_loops, fly_own_law
from sim_bridge.estimator import EstimatorModel
from sim_bridge.wind import NO_AIRSPEED_LIVE, WIND_PARAMS, Wind

from . import commander, failsafe, land_detector, mission, navigator, offboard
from .commander import MISSION, OFFBOARD, Event, Status
from .mission_protocol import MissionManager

__all__ = ["Vehicle", "thrust_body_z"]

_LEVEL_IDLE = (0.0, 0.0, 0.0, 0.0)
READ_ONLY = "read-only: the simulated airframe's"   # SIH_MASS, SIH_IXX, ... refused (a STATUSTEXT fits 50 chars)


class Vehicle:
    """State, PX4 rules, attitude loop and physics of one vehicle (sans I/O)."""

    def __init__(self, cfg: VehicleConfig, control: ControllerParams | None = None, sysid: int = 1, compid: int = 1,
                 noise_seed=None):
        """``noise_seed``: the first flight's measurement-noise seed, any seed numpy's default_rng takes (default
        the conditions' ``seed``; a Monte Carlo draw's is [seed, draw])."""
        control = control or ControllerParams()
        self.cfg = cfg
        self.control = control
        self.sysid, self.compid = int(sysid), int(compid)
        self.T = float(control.T)
        self.T_us = int(round(self.T * 1e6))
        cond = cfg.conditions
        check_control_period(self.T, cond.physics_dt, latency=cond.estimator.latency)
        self.prof = cfg.profile
        self.g = cond.vehicle.g
        ground_z = 0.0 if self.prof.ground else None
        self.airframe = load_airframe(self.prof.airframe) if self.prof.airframe is not None else None
        start_params = dict(cfg.params)
        if self.airframe is not None:
            # A rotor airframe (sim_bridge.rotorcraft): its hover command is MPC_THR_HOVER unless the config gives one
            self.dyn = RotorcraftDynamics(self.airframe, self.g, cond.physics_dt, ground_z, cond.perturbation)
            start_params.setdefault("MPC_THR_HOVER", round(self.airframe.hover_throttle(self.g), 4))
            wind_n, wind_e = cond.wind.mean_from       # SIH_WIND_N / _E start at the configured mean wind
            start_params.setdefault("SIH_WIND_N", wind_n)
            start_params.setdefault("SIH_WIND_E", wind_e)
        else:
            self.dyn = QuadrotorDynamics(cond.vehicle, cond.perturbation, cond.disturbance, cond.physics_dt,
                                         voltage_limits=self.prof.voltage_limits, ground_z=ground_z)
        true = self.dyn.true                  # what is flown (a Monte Carlo draw's perturbed vehicle included)
        flown = ((true.mass, *true.inertia) if self.airframe is not None else (true.m, true.Jx, true.Jy, true.Jz))
        self.params = ParamStore(control.attitude, overrides=start_params, persist_path=cfg.param_file,
                                 where="config params", T=float(control.T),
                                 pinned={n: (v, READ_ONLY) for n, v in zip(AIRFRAME_PARAMS, flown)})
        self.inner = None       # PX4's inner loops (profile inner_loop: px4), else the attitude law self.att
        if self.prof.inner_loop == "px4":
            self.inner = InnerLoops(self.params.px4_inner_params(), self.airframe.allocator_effectiveness,
                                    self.prof.inner_loop_rate)
            check_control_period(self.T, self.inner.dt, over_the_wire=False)
            check_control_period(self.inner.dt, cond.physics_dt, over_the_wire=False)
        self.dyn.reset(cond.initial_position, cond.initial_attitude)
        # The wind (sim_bridge.wind), sampled once a period from the vehicle's start and held over its physics
        # steps (its fastest content, the gust's and the turbulence's, is far below 200 Hz).
        self.wind = Wind(cond.wind, self.T) if not cond.wind.calm else None
        # What the estimator publishes (sim_bridge.estimator): late, noisy; None: the measurement as it is.
        self.estimator = EstimatorModel(cond.estimator, self.T) if not cond.estimator.ideal else None
        self._estimate = None
        self._noise_hold = noise_hold(cond.noise, self.T)        # periods a sample is held (1, or Simulink's Ts / T)
        self._noise_seed = cond.seed if noise_seed is None else noise_seed
        self._seed_noise(self._sub_seed(0))                       # disarmed periods; a flight re-seeds
        self._flights = 0
        self.att = AttitudeController(self.params.attitude_params(), self.T)
        self.att.reset(*cond.initial_attitude)
        self._att_dirty = False
        self._att_next: list = []       # [generation, law or error text] of a design made off the control loop
        self._att_gen = 0
        self._att_values = dict(self.params.values)    # the parameters the law in use was built from
        self.pos: PositionController | None = None
        self.t_us = 0
        # Reported status (changes at once) and latched state (what the physics flies this period).
        self.status = Status(landed=bool(self.prof.ground and self.dyn.s[2] <= 1e-9))
        self._l_armed = False
        self._l_mode = (self.status.main, self.status.sub)
        self._l_behaviour = self.status.behaviour
        self.nav: navigator.Reference | None = None    # the auto behaviour's reference, while one flies
        # Offboard set-point (paper frame) and signal.
        self.sp = None          # (phi_d, theta_d, psi_d, U1)
        self.sp_q = (1.0, 0.0, 0.0, 0.0)
        self.sp_thrust = 0.0
        self.sp_stamp_ms = -1
        self.sp_time_us = None  # sim time of the last offboard signal
        self.sp_rates = None    # FRD body rates of a body-rate set-point (None: attitude or position)
        self.sp_target: offboard.PositionTarget | None = None   # a SET_POSITION_TARGET_LOCAL_NED's target
        self.sp_target_us = 0   # sim time that target arrived
        self._sp_kind = None    # what the onboard loops flew last period in offboard ("attitude", "rates", ...)
        self._off_ref = None    # the offboard reference (rates: angles; position, velocity: a navigator.Reference)
        self._shape_xyz = self._shape_psi = None   # the built-in position loop's reference shaping (made together)
        self._shape_v0 = (0.0, 0.0, 0.0)             # the velocity the shaped reference starts with
        self._velocity_ramp = VelocityRamp(self.T)   # a velocity set-point's reference velocity, ramped
        self.position_reference = None   # (x, y, z, psi) the built-in position loop tracked last period, or None
        self.position_reference_velocity = (0.0, 0.0, 0.0)   # that reference's velocity (paper frame, m/s)
        self.setpoints = 0
        # Missions: the stored lists and the protocol (mission_protocol), the flight through them (mission).
        self.missions = MissionManager(dialect.load(), self.sysid, self.compid)
        self.mission_run: mission.Run | None = None
        self._mission_jumps = 0                 # the MissionManager.jumps the flight follows
        self._mission_plan: tuple = ()
        self.mission_reached: list[int] = []    # items reached, for MISSION_ITEM_REACHED
        self.mission_changed = False            # the current item or the mission state changed
        self.boot_unix_us = 0                   # SYSTEM_TIME: the wall clock when the vehicle booted (set by the link)
        self.events: list[Event] = []
        self.rx_rejected: Counter = Counter()   # the link layer's gate counts (SYS_STATUS errors_*)
        self.meas = (0.0,) * 6
        # Called with (time_usec, true state) once per armed control period, if set (ground-truth record).
        self.truth_sink = None
        self.att_ref = _LEVEL_IDLE    # (phi_d, theta_d, psi_d, U1) tracked last period
        self.commanded = _LEVEL_IDLE
        self.reset_counter = 0   # ODOMETRY.reset_counter: +1 whenever the state is reset (paper profile, arming)
        self._period = 0
        self._pub = (None, None)
        self._wind_from_params()        # a parameter file may hold another mean wind than the configured one

    # ------------------------------------------------------------------ the reported status
    armed = property(lambda self: self.status.armed)
    main = property(lambda self: self.status.main)
    sub = property(lambda self: self.status.sub)
    terminated = property(lambda self: self.status.terminated)
    failsafe = property(lambda self: self.status.failsafe)
    landed = property(lambda self: self.status.landed)
    took_off = property(lambda self: self.status.took_off)
    behaviour = property(lambda self: self.status.behaviour)

    @property
    def hover(self) -> float:
        return self.params.get("MPC_THR_HOVER")

    @property
    def u1_max(self) -> float:
        return self.g / self.hover

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    def event(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.events.append(Event(severity, text[:50]))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    def _apply(self, status: Status, events) -> None:
        self.status = status
        if events:
            self.events.extend(events)

    def system_status(self) -> int:
        return commander.system_status(self.status)

    def landed_state(self) -> int:
        return land_detector.landed_state(self.status, self.prof.ground)

    def offboard_signal_ok(self) -> bool:
        return commander.offboard_signal_ok(self.sp_time_us, self.t_us, self.params.get("COM_OF_LOSS_T"))

    def arming_blocker(self) -> str | None:
        return commander.arming_blocker(self.status, self.offboard_signal_ok(), self.missions.valid())

    def mission_state(self) -> int:
        """MISSION_CURRENT.mission_state (MISSION_STATE)."""
        run = self.mission_run
        if not self.missions.mission:
            return mavlink.MISSION_STATE_NO_MISSION
        if run is None or run.version != self.missions.version:
            return mavlink.MISSION_STATE_NOT_STARTED
        if run.phase == "done":
            return mavlink.MISSION_STATE_COMPLETE
        active = self._l_armed and self._l_behaviour == MISSION
        return mavlink.MISSION_STATE_ACTIVE if active else mavlink.MISSION_STATE_PAUSED

    # ------------------------------------------------------------------ offboard set-points
    def on_setpoint(self, msg) -> None:
        """An accepted SET_ATTITUDE_TARGET (checked by :func:`.offboard.check_attitude_target`)."""
        if msg.type_mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET:
            thrust = -thrust_body_z(msg)
        else:
            thrust = float(msg.thrust)
        U1 = frames.normalized_to_thrust(thrust, self.hover, self.g)
        self.sp_thrust = thrust
        self.sp_target = None
        if msg.type_mask & offboard.RATES_ONLY:
            self.sp_rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
            self.sp = (None, None, None, U1)
        else:
            q = tuple(float(c) for c in msg.q)
            phi, theta, psi = frames.ned_quaternion_to_paper_euler(q)
            self.sp_q = q
            self.sp_rates = None
            self.sp = (phi, theta, psi, U1)
        self._signal(msg.time_boot_ms)

    def on_position_target(self, msg) -> None:
        """An accepted SET_POSITION_TARGET_LOCAL_NED (checked by :func:`.offboard.check_position_target`)."""
        self.sp_target = offboard.position_target(msg, -self.meas[5])
        self.sp_target_us = self.t_us
        self.sp_rates = None
        self._signal(msg.time_boot_ms)

    def _signal(self, stamp_ms) -> None:
        self.sp_stamp_ms = int(stamp_ms)
        self.sp_time_us = self.t_us
        self.setpoints += 1

    # ------------------------------------------------------------------ commands
    def command(self, cmd: int, p: tuple) -> int:
        """A flight command (COMMAND_LONG/INT ``cmd``, params p[0..6]); returns the MAV_RESULT.

        Message requests and intervals are the link's business (:mod:`sim_bridge.server`).
        """
        cmd = int(cmd)
        if cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and self.missions.set_current(int(p[0]))
            self.mission_changed = self.mission_changed or ok
            return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_MISSION_START and math.isfinite(p[0]) and p[0] >= 0:
            # param1: the first item to fly (PX4 sets the current item whenever it is given).
            if not self.missions.set_current(int(p[0])):
                return mavlink.MAV_RESULT_DENIED
        out = commander.command(self.status, cmd, p, now_us=self.t_us, signal_ok=self.offboard_signal_ok(),
                                ground=self.prof.ground, home_alt=self.cfg.home.alt,
                                mission_ok=self.missions.valid())
        self._apply(out.status, out.events)
        return out.result

    def request_mode(self, main: int, sub: int) -> int:
        """A user's change to PX4 mode (main, sub) (SET_MODE); returns the MAV_RESULT."""
        out = commander.request_mode(self.status, main, sub, signal_ok=self.offboard_signal_ok(),
                                     mission_ok=self.missions.valid())
        self._apply(out.status, out.events)
        return out.result

    def _diverged(self) -> None:
        """The control loops commanded a non-finite or absurd input: terminate the flight, as PX4 would."""
        self.event("Control loop diverged: flight termination", mavlink.MAV_SEVERITY_CRITICAL)
        self.status = commander.set_mode(self.status, MainMode.TERMINATION, 0)
        self._att_dirty = True          # rebuild the attitude law from scratch before any later flight
        self.commanded = _LEVEL_IDLE
        try:
            self._idle()
        except ValueError:
            pass                        # the state itself is no longer finite: leave it where it is

    # ------------------------------------------------------------------ parameters
    def set_param(self, name: str, value: float) -> str | None:
        if name == "MPC_THR_HOVER" and self.armed:
            # It scales the thrust set-points (U1_max = g / MPC_THR_HOVER); a change in flight would make
            # the companion's and the vehicle's thrust disagree.
            return "MPC_THR_HOVER cannot change while armed"
        if name in WIND_PARAMS and self.airframe is None and value != 0:
            return NO_AIRSPEED_LIVE
        err = self.params.set(name, value)
        if err is None and name in WIND_PARAMS:
            self._wind_from_params()
        if err is None and name.startswith("ATT_"):
            self._att_dirty = True
        if err is None and name in PX4_INNER_PARAMS and self.inner is not None:
            self.inner.set_params(self.params.px4_inner_params())     # as PX4's modules on parameter_update
        return err

    def _wind_from_params(self) -> None:
        """The mean wind SIH_WIND_N / SIH_WIND_E ask for, from the next period (a calm vehicle gets its wind
        now, on its own clock)."""
        want = (self.params.get("SIH_WIND_N"), self.params.get("SIH_WIND_E"))
        if self.wind is None:
            if want == (0.0, 0.0):
                return
            self.wind = Wind(self.cfg.conditions.wind, self.T)
            self.wind.t = self._period * self.T
        if want != (-self.wind.mean[0], -self.wind.mean[1]):
            self.wind.set_mean(*want)

    def _redesign(self) -> None:
        """Build the attitude law for the current parameters.  A small design (N Nu <= SYNC_DESIGN_MAX: a few
        ms) is made here; a larger one (N = 5000, Nu = 2000 takes 0.5 s) on a worker thread while the old law
        keeps flying, swapped in at the first period boundary after it is done (the newest request wins)."""
        self._att_gen += 1
        gen, params, values = self._att_gen, self.params.attitude_params(), dict(self.params.values)
        if params.gpc.N * params.gpc.Nu <= SYNC_DESIGN_MAX or params.controller != "adrc-gpc":
            self._att_next = [gen, AttitudeController(params, self.T), values]
            return

        def work():
            try:
                law = AttitudeController(params, self.T)    # LAPACK releases the GIL: the control loop runs on
            except ValueError as exc:
                law = str(exc)
            if gen == self._att_gen:
                self._att_next = [gen, law, values]

        threading.Thread(target=work, name="attitude-design", daemon=True).start()

    def controller_kind(self) -> str:
        return ATT_CTRL_KINDS[int(self.params.get("ATT_CTRL"))]

    # ------------------------------------------------------------------ the period
    def begin_period(self) -> None:
        """Latch arming and mode for the period at t, and form the measurement at t."""
        dyn = self.dyn
        s = self.status
        mode = (s.main, s.sub)
        if s.armed != self._l_armed:
            if s.armed:
                self._on_arm_latched()
            else:
                self._on_disarm_latched()
            self._l_armed = s.armed
            self._l_mode = None
        if self.params.persist_notice is not None:
            notice = self.params.take_persist_notice()      # saving failed (the value is set): say so
            if notice:
                self.event(notice, mavlink.MAV_SEVERITY_WARNING)
        if self._att_dirty:
            self._att_dirty = False
            self._redesign()
        if self._att_next and self._att_next[0] == self._att_gen:
            _, law, values = self._att_next
            self._att_next = []
            if isinstance(law, str):
                # The design failed: keep the law in use and the parameters it was built from.
                self.params.values.update(self._att_values)
                self.event(f"Attitude law not changed: {law}"[:50], mavlink.MAV_SEVERITY_WARNING)
            else:
                self.att = law
                self._att_values = values
                self.att.reset(*dyn.s[3:6])
        if self.wind is not None:
            dyn.air = self.wind.step()
        x = dyn.s
        nz = self._noise_sample()
        self.meas = (x[0] + nz[0], x[1] + nz[1], x[2] + nz[2], x[3] + nz[3], x[4] + nz[4], x[5] + nz[5])
        if self.estimator is not None:
            self._estimate = self.estimator.step(self.meas, x[6:9], x[9:12])
        if self.truth_sink is not None and self._l_armed:
            self.truth_sink(self.t_us, x)
        self._period += 1
        if mode != self._l_mode:
            self._l_mode = mode
            self._l_behaviour = commander.behaviour(*mode)
            if self._l_armed:
                self._enter_behaviour(self._l_behaviour)

    def _on_arm_latched(self) -> None:
        cond = self.cfg.conditions
        # Each flight draws its noise from its own seeded stream, so a run does not depend on how long the
        # vehicle freewheeled before it: the first flight uses ``seed`` itself (as the in-process runner).
        self._flights += 1
        self._seed_noise(self._noise_seed if self._flights == 1 else self._sub_seed(self._flights))
        if self.prof.freeze_disarmed:
            # The experiment starts here: the configured initial state at rest, disturbance time 0.
            self.dyn.reset(cond.initial_position, cond.initial_attitude, t=0.0)
            self.att.reset(*cond.initial_attitude)
            self.reset_counter = (self.reset_counter + 1) & 0xFF
        else:
            self.att.reset(*self.dyn.s[3:6])
        self.status = replace(self.status, arm_t_us=self.t_us)   # COM_DISARM_PRFLT counts from the first armed period

    def _sub_seed(self, k: int) -> list:
        """The seed of stream ``k`` below the noise seed: [seed, k] (its entries, then k, for a sequence seed)."""
        s = self._noise_seed
        return [*s, k] if isinstance(s, (list, tuple)) else [s, k]

    def _seed_noise(self, seed) -> None:
        self.noise = MeasurementNoise(self.cfg.conditions.noise, seed)
        self._noise_sample = held_sampler(self.noise.sample, self._noise_hold)

    def _on_disarm_latched(self) -> None:
        if self.prof.freeze_disarmed:
            self.dyn.reset(self.cfg.conditions.initial_position, self.cfg.conditions.initial_attitude, t=0.0)
        self.nav = None
        self._sp_kind = None
        if self.mission_run is not None and self.mission_run.phase == "done":
            # A finished mission starts again from its first item at the next flight (PX4 resets it on landing).
            self.mission_run = None
            self.missions.current = 0
            self.mission_changed = True

    def _enter_behaviour(self, b: str) -> None:
        """Start the navigator's reference for behaviour ``b`` (a fresh one at the measured state)."""
        fresh = self.nav is None
        self._sp_kind = None
        self.nav = navigator.enter(self.nav, b, self.meas, self.status.takeoff_alt, self.params.get("MIS_TAKEOFF_ALT"))
        if self.nav is None:
            return
        if fresh:
            # In motion (a failsafe hold after offboard, a mode change in flight): the reference starts with the
            # vehicle's velocity and brakes at MPC_ACC_HOR to the braking point, so the loop never chases a
            # point left behind (from 10 m/s the paper profile's loop diverged doing so).
            v = tuple(float(u) for u in self.dyn.s[6:9])
            if b == commander.HOLD and any(v):
                self.nav = navigator.braking_point(self.nav, v, self.params.get("MPC_ACC_HOR"))
            self._restart_position_loop(v)
        if b == MISSION:
            self._start_mission(resume=True)

    def _restart_position_loop(self, velocity=(0.0, 0.0, 0.0)) -> None:
        """The position loop and its reference shaping start afresh at the measured state (the reference moving
        at ``velocity``)."""
        self._position_loop().reset(*self.meas[:3])
        self._shape_xyz = None
        self._shape_v0 = velocity

    def _position_loop(self) -> PositionController:
        """The built-in position loop (the paper's design, eq. (3)-(6)), made at first use.  On a profile with
        limits it leaves thrust headroom (MPC_THR_MAX) and keeps the tilt within MPC_TILTMAX_AIR, as the
        realistic missions do for the companion's loop; the paper profile's ideal vehicle flies it unlimited
        but for the thrust range."""
        if self.pos is None:
            tilt = math.radians(self.params.get("MPC_TILTMAX_AIR"))
            u1_max = self.u1_max
            if self.prof.tilt_max is not None:
                tilt = min(tilt, self.prof.tilt_max)
                u1_max *= self.params.get("MPC_THR_MAX")
            lim = ThrustLimits(u1_min=None if self.prof.reverse_thrust else 0.0, u1_max=u1_max, tilt_max=tilt)
            self.pos = PositionController(self.control.position, self.T, limits=lim, gravity=self.g)
        return self.pos

    # ------------------------------------------------------------------ missions
    def _start_mission(self, resume: bool) -> None:
        """Fly the stored mission from its current item (resuming a paused flight of the same mission)."""
        ms = self.missions
        run = self.mission_run
        if resume and run is not None and run.version == ms.version and self._mission_jumps == ms.jumps:
            if run.phase != "done":
                self.mission_run = replace(run, phase="go")
            return
        self._mission_jumps = ms.jumps
        self._mission_plan = mission.legs(ms.mission, self.cfg.home)
        self.mission_run = mission.start(ms.version, ms.current, self._mission_plan, self.status.landed,
                                         self.params.values)
        self.mission_changed = True

    def _mission_reference(self):
        ms = self.missions
        run = self.mission_run
        if run is None or run.version != ms.version or self._mission_jumps != ms.jumps:
            self._start_mission(resume=False)     # a new mission, or a new current item, while flying
        was_done = self.mission_run.phase == "done"
        run, self.nav, reached, then = mission.advance(
            self.mission_run, self.nav, self._mission_plan, self.meas[:3], self.t_us, self.T, self.params.values,
            self.status.landed, self.prof.ground, psi=self.meas[5])
        self.mission_run = run
        n = len(self._mission_plan)
        current = min(run.index, max(n - 1, 0))
        if reached or current != ms.current:
            self.mission_reached.extend(reached)
            self.mission_changed = True
        ms.current = current
        if run.phase == "done" and not was_done:
            self.event("Mission finished")
        if then == "rtl":
            self.status = commander.set_mode(self.status, MainMode.AUTO, AutoSubMode.RTL)
        return self.nav

    def _reference(self):
        """(phi_d, theta_d, psi_d, U1) the attitude loop tracks this period."""
        m = self.meas
        if self._l_behaviour == OFFBOARD:
            return self._offboard_reference()
        if self.nav is None:
            return (0.0, 0.0, m[5], 0.0)
        if self._l_behaviour == MISSION:
            a = self._mission_reference()
        else:
            a = self.nav = navigator.advance(self.nav, self.T, self.params.values, self.prof.ground)
        return self._track(a)

    def _offboard_reference(self):
        """The attitude loop's reference from the newest offboard set-point (:mod:`.offboard`)."""
        m = self.meas
        tgt = self.sp_target
        kind = tgt.kind if tgt is not None else \
            "rates" if self.sp_rates is not None else "attitude" if self.sp is not None else None
        if kind != self._sp_kind:
            # A new kind of set-point starts from where the vehicle is (bumpless).
            self._sp_kind = kind
            if kind == "rates":
                self._off_ref = (m[3], m[4], m[5])
            elif kind in ("position", "velocity", "acceleration"):
                self._off_ref = navigator.Reference(OFFBOARD, m[0], m[1], m[2], m[5])
                self._velocity_ramp.reset()
                self._restart_position_loop()
        if kind is None:
            return (0.0, 0.0, m[5], 0.0)
        if kind == "attitude":
            # The quaternion fixes yaw modulo 2 pi: take the turn closest to the measured yaw.
            phi_d, theta_d, psi_d, U1 = self.sp
            return (phi_d, theta_d, frames.wrap_near(psi_d, m[5]), U1)
        if kind == "rates":
            phi, theta, psi = self._off_ref
            d = frames.frd_body_rates_to_paper_rates(phi, theta, *self.sp_rates)
            self._off_ref = (phi + d[0] * self.T, theta + d[1] * self.T, psi + d[2] * self.T)
            return (*self._off_ref, self.sp[3])
        ref = self._off_ref
        params = self.params.values
        if tgt.psi is not None:
            ref = replace(ref, psi=tgt.psi)
        elif tgt.dpsi is not None:
            ref = replace(ref, psi=ref.psi + tgt.dpsi * self.T)
        if kind == "acceleration":
            self._off_ref = replace(ref, x=m[0], y=m[1], z=m[2])
            U1, phi_d, theta_d = self._position_loop().accelerate(*tgt.acc, m[5])
            return phi_d, theta_d, self._shaped(self._off_ref)[3], U1
        velocity, accel, ramp = tgt.vel, None, None
        if kind == "position" and tgt.vel is not None:
            # A trajectory set-point: the position moves at the given velocity, changing at the given acceleration,
            # both fed forward (PX4 adds them), and moves on by them between set-points.
            (x, y, z), velocity = offboard.trajectory_point(tgt.pos, tgt.vel, (self.t_us - self.sp_target_us) * 1e-6,
                                                            tgt.acc)
            accel = tgt.acc
            ref = replace(ref, x=x, y=y, z=z)
        elif kind == "position":
            # Approached as the auto modes fly (a bounded velocity): a raw step would ask the loop for more
            # tilt and thrust than the vehicle has.
            ref, _ = navigator.move_toward(ref, *tgt.pos, None, params["MPC_XY_CRUISE"], params, self.T)
        else:
            # The reference moves at the set-point's velocity reached within MPC_ACC_HOR and MPC_JERK_MAX (from
            # rest when the velocity control began), so the shaper follows it without a lag to make up.
            ramp = self._velocity_ramp
            velocity = ramp.step(tgt.vel, params["MPC_ACC_HOR"], params["MPC_JERK_MAX"])
            x, y, z = offboard.velocity_reference((ref.x, ref.y, ref.z), velocity, m[:3], self.T)
            ref = replace(ref, x=x, y=y, z=z)
        self._off_ref = ref
        return self._track(ref, velocity, goal=tgt.vel if ramp is not None else velocity, ramp=ramp, accel=accel)

    def _shaped(self, ref, velocity=None, accel=None) -> tuple[float, float, float, float]:
        """(x, y, z, psi) of ``ref`` through the reference shaping: acceleration at most MPC_ACC_HOR, yaw rate
        and acceleration at most MPC_YAWRAUTO_MAX / _ACC (the shapers of companion.control.shaping, as PX4
        smooths its set-points before the position controller); ``velocity``: the reference's own, when it
        moves at a known velocity (matched, not lagged); ``accel``: its acceleration, when known (followed,
        MPC_ACC_HOR bounding only the correction about it)."""
        p = self.params.values
        if self._shape_xyz is None:
            self._shape_xyz = ReferenceShaper(100.0, p["MPC_ACC_HOR"], self.T, axes=3)
            self._shape_xyz.reset(self.meas[:3], self._shape_v0)
            self._shape_psi = ReferenceShaper(math.radians(p["MPC_YAWRAUTO_MAX"]),
                                              math.radians(p["MPC_YAWRAUTO_ACC"]), self.T, axes=1)
            self._shape_psi.reset((self.meas[5],))
        x, y, z = self._shape_xyz.step((ref.x, ref.y, ref.z), velocity, accel)
        psi_now = self._shape_psi.r[0]
        (psi,) = self._shape_psi.step((frames.wrap_near(ref.psi, psi_now),))
        self.position_reference = (x, y, z, psi)
        self.position_reference_velocity = tuple(self._shape_xyz.v)
        return x, y, z, psi

    def _track(self, ref, velocity=None, goal=None, ramp=None, accel=None):
        """The attitude loop's reference from the built-in position loop tracking the shaped ``ref``, its rates fed
        forward (ADRC, PID); ``velocity``: the reference's own when it moves at a known velocity (a velocity or
        trajectory set-point), which the shaper matches; ``goal``: the set-point's velocity, with which the GPC
        previews the shaped reference over its horizon (:meth:`_window`; AUTO modes and position set-points: r(k)
        held); ``ramp``: a velocity set-point's ramp, whose run ahead is the window's velocity; ``accel``: a
        trajectory set-point's acceleration, when it gives one (followed by the shaper, and the window's velocity
        changes at it)."""
        m = self.meas
        x, y, z, psi = self._shaped(ref, velocity, accel)
        sh = self._shape_xyz
        pos = self._position_loop()
        ahead = None
        if goal is not None and pos.preview_gains is not None and self.prof.position_preview:
            ahead = self._window(sh, goal, pos.horizon, ramp, accel)
        U1, phi_d, theta_d = pos.step((x, y, z), (m[0], m[1], m[2], m[5]), (m[3], m[4]), ahead=ahead,
                                      rates=(sh.v, sh.a))
        return phi_d, theta_d, psi, U1

    def _window(self, sh, goal, N: int, ramp=None, accel=None):
        """The shaped reference at the next N periods, shape (3, N), as it will be while the set-point holds: a
        velocity set-point's ``ramp`` run ahead (which the shaper follows exactly), or a trajectory set-point's
        path once the shaper has caught up, its velocity reaching ``goal`` at MPC_ACC_HOR (and, with ``accel``,
        changing at it: the set-point's path, p + v t + a t^2 / 2).  O(N): a slice of the ramp's run (made once
        per set-point) or elementwise, and a cumulative sum."""
        T = self.T
        p = self.params.values
        if ramp is not None:
            v = ramp.future(goal, N, p["MPC_ACC_HOR"], p["MPC_JERK_MAX"])
        else:
            t = np.arange(1, N + 1, dtype=float) * T
            dv = p["MPC_ACC_HOR"] * t[None, :]                                         # reachable by k+j
            v0 = np.array(sh.v, float)[:, None]
            v = v0 + np.minimum(np.maximum(np.array(goal, float)[:, None] - v0, -dv), dv)
            if accel is not None:
                v = v + np.array(accel, float)[:, None] * t[None, :]
        return np.array(sh.r, float)[:, None] + np.cumsum(v * T, axis=1)

    @functools.cached_property
    def full_voltage(self) -> float:
        """The highest rotor voltage: the profile's limit, or twice the hover voltage without one."""
        if self.prof.voltage_limits is not None:
            return self.prof.voltage_limits[1]
        hover = voltages_from_inputs(self.cfg.conditions.vehicle, (self.g, 0.0, 0.0, 0.0))
        return 2.0 * float(max(hover))

    def step(self) -> None:
        """Attitude loop on the latched set-point, then integrate eq. (1) over T and apply the rules at t + T."""
        dyn = self.dyn
        self.position_reference = None
        if self._l_armed and not self.status.terminated:
            phi_d, theta_d, psi_d, U1 = self._reference()
            tilt = self.prof.tilt_max
            if tilt is not None:
                phi_d = min(max(phi_d, -tilt), tilt)
                theta_d = min(max(theta_d, -tilt), tilt)
            self.att_ref = (phi_d, theta_d, psi_d, U1)
            if self.inner is not None:
                self._fly_px4(phi_d, theta_d, psi_d, U1)
            else:
                m = self.meas
                U2, U3, U4 = self.att.step((phi_d, theta_d, psi_d), (m[3], m[4], m[5]))
                self.commanded = (U1, U2, U3, U4)
                try:
                    if self.airframe is not None:
                        fly_own_law(dyn, self.commanded, self.T)
                    else:
                        dyn.advance(self.commanded, self.T)
                except ValueError:
                    self._diverged()
                else:
                    if self.prof.voltage_limits is not None:
                        _, a2, a3, a4 = dyn.nominal_inputs_from_voltages()
                        self.att.applied(a2, a3, a4)
        elif self._l_armed or not self.prof.freeze_disarmed:
            self.commanded = _LEVEL_IDLE
            self._idle()
        self.t_us += self.T_us
        self._apply_rules()

    def _fly_px4(self, phi_d, theta_d, psi_d, U1) -> None:
        """One period of PX4's inner loops on the attitude set-point and normalized thrust U1 MPC_THR_HOVER / g."""
        thrust = min(max(frames.thrust_to_normalized(U1, self.hover, self.g), 0.0), 1.0)
        self.commanded = (U1, 0.0, 0.0, 0.0)
        q_sp = frames.paper_euler_to_ned_quaternion(phi_d, theta_d, psi_d)
        try:
            fly_inner_loops(self.dyn, self.inner, q_sp, thrust, self.T, landed=self.status.landed)
            if not all(math.isfinite(v) for v in self.dyn.p + self.dyn.q):
                raise ValueError("state not finite")
        except ValueError:
            self._diverged()

    def _idle(self) -> None:
        """A period with no attitude loop: disarmed, or armed and terminated (a rotor airframe's rotors stop)."""
        if self.airframe is not None:
            self.dyn.advance(self.T, None)
            if self.inner is not None:
                self.inner.reset(tuple(self.dyn.om))
        else:
            self.dyn.advance(self.commanded, self.T)

    def drag_force(self) -> tuple[float, float, float]:
        """The drag force the air puts on the vehicle now, N, paper frame (x North, y West, z Up): a rotor airframe's
        body and rotor drag in the wind (sim_bridge.rotorcraft); zero on the paper's eq. (1)."""
        if self.airframe is None:
            return (0.0, 0.0, 0.0)
        n, e, d = self.dyn.drag_force()
        return (n, -e, -d)

    def attitude_disturbance(self) -> tuple[float, float, float]:
        """Eq. (50)'s disturbance the dynamics applies now, rad/s^2 on roll, pitch and yaw (the paper's and the
        realistic profile's ``disturbance: {kind: paper}``); zeros without one, and on a rotor airframe."""
        if self.airframe is not None:
            return (0.0, 0.0, 0.0)
        return self.dyn.disturbance_now()

    def attitude_disturbance_estimate(self) -> tuple[float, float, float]:
        """The attitude ESOs' total-disturbance estimate z3 (rad/s^2; eq. (9)-(11)) after the last period, as its
        ADRC_ESO_STATE carries it; NaN where the vehicle flies PX4's inner loops (no observer) or a PID."""
        if self.inner is not None:
            return (math.nan, math.nan, math.nan)
        return tuple(float(ch[2]) for ch in self.att.telemetry())

    def motor_outputs(self) -> tuple[float, ...]:
        """The motors' commands of the last period, 0..1 (rotor voltages over the full voltage on eq. (2))."""
        if self.airframe is not None:
            return tuple(self.dyn.outputs)
        full = self.full_voltage
        return tuple(min(max(u / full, 0.0), 1.0) for u in self.dyn.voltages)

    def _landing(self) -> bool:
        """The navigator is landing the vehicle: AUTO_LAND, or the mission's land item (the land detector's input)."""
        if self.nav is None or not self._l_armed:
            return False
        if self._l_behaviour == commander.LAND:
            return True
        run = self.mission_run
        return self._l_behaviour == MISSION and run is not None and run.landing

    def _apply_rules(self) -> None:
        """PX4's rules on the true state at t + T: land detector; then, armed, the navigator's completions,
        auto-disarm and the offboard-loss failsafe (Commander::run: handleAutoDisarm before
        handleModeIntentionAndFailsafe)."""
        t = self.t_us
        x = self.dyn.s
        ground = self.prof.ground
        landing = self._landing()
        s, events = land_detector.update(self.status, t, x[2], x[8], self.dyn.on_ground, ground=ground,
                                         landing=landing)
        if s.armed:
            params = self.params.values
            s, ev = navigator.update(s, self.nav, x[0], x[1], x[2], x[6], x[7])
            events += ev
            s, ev = land_detector.auto_disarm(s, t, params, ground=ground, landing=landing)
            events += ev
            if s.armed:
                s, ev = failsafe.update(s, t, self.offboard_signal_ok(), self.sp_time_us, params)
                events += ev
        self._apply(s, events)

    # ------------------------------------------------------------------ state for telemetry
    def published_state(self):
        """Measured (estimate) state in NED/FRD: position, quaternion, NED velocity, FRD rates, NED Euler angles."""
        if self._pub[0] == self._period:
            return self._pub[1]
        if self._estimate is not None:
            pose, vel, rates = self._estimate
            out = self._ned_state(pose, vel, rates)
        else:
            out = self._ned_state(self.meas)
        self._pub = (self._period, out)
        return out

    def true_state(self):
        """The same for the true pose (ground truth, no noise)."""
        return self._ned_state(self.dyn.s)

    def _ned_state(self, pose, vel=None, rates=None):
        """(pos, q, vel, rates, euler) in NED/FRD for paper-frame ``pose`` (x, y, z, phi, theta, psi);
        velocity and Euler rates (paper frame) the true ones unless given (the estimator's)."""
        s = self.dyn.s
        if rates is None:
            vel, (phi, theta), rates = s[6:9], s[3:5], s[9:12]
        else:
            phi, theta = pose[3], pose[4]
        roll, pitch, yaw = frames.paper_euler_to_ned_euler(pose[3], pose[4], pose[5])
        return (frames.paper_to_ned(pose[0:3]), frames.euler_to_quaternion(roll, pitch, yaw),
                frames.paper_to_ned(vel), frames.paper_rates_to_frd_body_rates(phi, theta, *rates),
                (roll, pitch, yaw))

    def attitude_target_ned(self):
        """(q, thrust) of what the attitude loop tracks, NED, thrust normalized (a norm: >= 0)."""
        phi_d, theta_d, psi_d, U1 = self.att_ref
        q = frames.paper_euler_to_ned_quaternion(phi_d, theta_d, psi_d)
        return q, abs(frames.thrust_to_normalized(U1, self.hover, self.g))


def thrust_body_z(msg) -> float:
    """thrust_body[2] of a SET_ATTITUDE_TARGET (MAVLink 2 extension; not in the binding's fields)."""
    buf = bytes(msg.get_msgbuf())
    v2 = buf[0] == mavlink.PROTOCOL_MARKER_V2
    signed = 13 if (v2 and len(buf) > 2 and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED) else 0
    payload = buf[10:len(buf) - 2 - signed] if v2 else buf[6:len(buf) - 2]
    payload = payload + bytes(max(0, 51 - len(payload)))
    return struct.unpack_from("<f", payload, 47)[0]
