"""The companion's MAVLink side: one event loop over a MAVLink 2 UDP link, and nothing but I/O.

:class:`OffboardClient` reads the link (``select``), passes every datagram
through the inbound gate, turns what the vehicle says into events of the phase
machine (:mod:`companion.offboard.phases`) and carries out its actions:
commands (sent again until their COMMAND_ACK comes), parameter reads, stream
intervals, setpoints (the control step of :mod:`companion.offboard.step`),
log lines, the end of the flight.  It keeps the wall clock: the heartbeat wait,
command and parameter retries, the feedback watchdog and the resume wait are
its timers (vehicle time reaches the phases with each state).

It answers exactly one setpoint per state and never paces itself: the vehicle
is the clock.  It stops streaming when the feedback stops (the vehicle's
offboard-loss failsafe then takes over).

A command and the state it was sent at are bound together: while a command
waits for its COMMAND_ACK, the answer to the newest state is held (at most
``HOLD_FOR_ACK`` s), and the same state again (the vehicle's resend in
lockstep) sends the command again.  In lockstep the vehicle cannot leave the
period before the answer, so every command takes effect in the period after
the one it was sent at, however the link loses or delays the command or its
acknowledgement: a lossy flight is the clean one to the last digit.
"""
from __future__ import annotations

import gc
import math
import os
import select
import sys
import time
from array import array

from mavlink_defs import adrc_sitl as mavlink

from companion.flightplan import FlightPlan
from companion.control.params import CONTROLLER_KINDS
from companion.offboard import phases as ph
from companion.offboard.phases import (EXIT_FAILED, EXIT_FEEDBACK_LOST, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE,
                                       ClientOptions, State, transition)
from companion.offboard.record import FlightCsv, FlightResult, flight_metrics, percentiles
from companion.control.portable import add_up
from companion.offboard.step import ControlStep, Setpoint, VehicleState, decode_odometry, setpoint_frame
from mavlink_defs.connection import LOCKSTEP_SPIN, SpinPolicy
from mavlink_defs.dialect import send_frame
from mavlink_defs.px4 import TYPE_MASK_ATTITUDE, decode_custom_mode, mode_name
from mavlink_defs.tlog import TlogWriter

__all__ = ["COMPANION_SYSID", "COMPANION_COMPID", "TYPE_MASK_ATTITUDE", "ClientOptions", "OffboardClient"]

COMPANION_SYSID = 245                                  # an offboard script's own system id (not the vehicle's)
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
MASS_PARAM = "SIH_MASS"          # the vehicle's mass, kg (PX4 SIH's name): ADRC_ESO_STATE.disturbance = mass z3, N
ESO_INTERVAL_US = 100_000       # ADRC_ESO_STATE of the position loop at 10 Hz, the rate the vehicle sends its own
# Heartbeats of these are never the vehicle's autopilot.
_NOT_AUTOPILOTS = (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                   mavlink.MAV_TYPE_ADSB)
_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
_UDP_MAX = 65535
_BATCH_MAX = 256       # datagrams read per turn: the timers (heartbeat, watchdog) run between batches
# s the answer to a state may wait for the acknowledgement of a command sent with it: long enough for a loaded
# host (an acknowledgement 50 ms late was seen under a full test run), short of COM_OF_LOSS_T and of the vehicle's
# lockstep timeout (1 s each); in real time an acknowledgement comes within milliseconds unless it is lost.
HOLD_FOR_ACK = 0.5
# s between two turns of the loop (each waits at most 50 ms) beyond which this process was not running: what
# queued meanwhile is history, drained unanswered (_drain_backlog).
STALL_GAP = 0.25
_STALL_GAP_NS = int(STALL_GAP * 1e9)
_ASK_MAX = 8          # addresses asked for a HEARTBEAT before the vehicle is found (_ask_heartbeat)


class _Stop(Exception):
    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


class OffboardClient:
    """The companion's MAVLink side: handshake, OFFBOARD entry, one setpoint per state, monitoring."""

    def __init__(self, conn, plan: FlightPlan, url: str = "", options: ClientOptions = ClientOptions(),
                 tlog: TlogWriter | None = None, csv_path=None, log=None, on_status=None,
                 signing_key: bytes | None = None):
        from mavlink_defs.gate import InboundGate
        self.conn = conn
        self.url = url
        self.plan = plan
        self.mission = mission = plan.mission
        self.params = params = plan.control
        self.opts = options
        self.tlog = tlog
        self.csv_path = csv_path
        self._csv: FlightCsv | None = None
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.on_status = on_status
        self.gate = InboundGate(COMPANION_SYSID, COMPANION_COMPID, module=getattr(conn, "dialect_module", None))
        self.mav = conn.mav
        self.signing = None
        if signing_key is not None:
            # MAVLink 2 signing: every frame sent signed; only signed frames accepted, and once the vehicle is
            # found only those of its autopilot (mavlink_defs.signing).
            from mavlink_defs.signing import SignatureCheck, enable_signing
            self.signing = SignatureCheck(signing_key)
            self.gate.signing = self.signing
            enable_signing(self.mav, signing_key, link_id=1)
        if tlog is not None:
            self.mav.set_send_callback(tlog.write)
        self.ph = ph.start(ph.PhaseConfig(
            period=params.T, controller=params.position.controller, takes_off=mission.takes_off,
            lands=mission.lands, loiter=mission.finish == "loiter" and not mission.lands, link=url, options=options))
        self._do = {ph.UseVehicle: self._use_vehicle, ph.ReadParam: self._read_param, ph.UseHover: self._use_hover,
                    ph.SetInterval: self._set_interval, ph.SendCommand: self._command,
                    ph.SendNeutral: self._send_neutral, ph.StartMission: self._start_mission, ph.Fly: self._fly,
                    ph.ResumeLaws: self._resume_laws, ph.Log: self._log, ph.Stop: self._stop}
        self.target = None              # (sysid, compid) of the vehicle's autopilot
        self.vehicle_addr = None        # its UDP address: once found, nothing else is read or written to
        self.foreign = 0                # datagrams from other addresses, dropped
        self.stale_states = 0           # states superseded by a newer one before they were answered
        self._airborne_at_arm = False   # the vehicle was armed and in the air before this companion armed it
        self._last_sp: Setpoint | None = None
        self._held: float | None = None    # wall time since which the newest answer waits for an acknowledgement
        # Lockstep: the last state came within half a control period of our answer (a real-time vehicle's comes a
        # period later).  Not "within LOCKSTEP_SPIN": then one slow wake-up from select made the next gap long
        # too, and the client slept through a run of periods after every stall of either process.
        self._spin = False
        self._spin_policy = SpinPolicy()   # polls only while the host has a core to spare
        self._lockstep_gap = 0.5 * params.T
        self._answered_at = 0.0            # perf_counter of the last answer sent
        self._rx_addr = None
        self._asked: set = set()          # addresses asked for their HEARTBEAT before the vehicle was found
        self.vehicle_type = None
        self.hover: float | None = None
        self.control: ControlStep | None = None
        self.stop_flag: tuple[int, str] | None = None
        self.landed_state: int | None = None
        self.main_mode: int | None = None
        self.mode_text: str | None = None
        self.armed: bool | None = None
        self.pending: dict[int, tuple] = {}   # command -> (params, sent_wall, tries, note)
        self._param: str | None = None        # the parameter being read
        # The vehicle's mass, kg, from SIH_MASS (PX4 SIH's parameter; a flight stack without it never answers and
        # the position loop's ADRC_ESO_STATE.disturbance stays NaN): the observers' z3 in newtons.
        self.mass: float | None = None
        self._param_sent = (0.0, 0)
        self._t_rx = 0
        self._last_state_wall: float | None = None
        self._last_state: VehicleState | None = None
        self._lost_since: float | None = None
        self._hb_next = 0.0
        self._status_next = 0.0
        self._flush_next = 0.0
        self._seg_last = -1
        self._eso_due_usec = 0          # the next ADRC_ESO_STATE of the position loop (ESO_INTERVAL_US)
        self._law_id = CONTROLLER_KINDS.index(plan.control.position.controller)
        self.states = 0
        self.setpoints = 0
        self.first_mission_usec: int | None = None
        self.last_mission_usec: int | None = None
        self.latency_ns = array("q")
        self.mode_history: list[str] = []
        self.epoch: dict[str, float] = {"start": time.time()}   # wall-clock marks, comparable across processes

    @property
    def phase(self) -> str:
        return self.ph.phase

    def _feed(self, event) -> None:
        """One event through the phase machine, then its actions in order."""
        self.ph, actions = transition(self.ph, event)
        for action in actions:
            self._do[type(action)](action)

    # -- the actions -------------------------------------------------------------------------------
    def _use_vehicle(self, a: ph.UseVehicle) -> None:
        self.target = (a.system, a.component)
        # Follow this vehicle only: its address is the one the companion reads from and writes to (pymavlink's
        # udpin would answer every sender, and a sender of a spoofed HEARTBEAT would be heard as the vehicle).
        self.vehicle_addr = self._rx_addr
        if self.vehicle_addr is not None and hasattr(self.conn, "clients"):
            self.conn.clients = {self.vehicle_addr}
            self.conn.clients_last_alive = {self.vehicle_addr: time.time()}
        if self.signing is not None:
            self.signing.sources = frozenset((self.target,))
        self.epoch["heartbeat"] = time.time()
        self.vehicle_type = a.type_name

    def _read_param(self, a: ph.ReadParam) -> None:
        self._param = a.name
        self._param_sent = (0.0, 0)
        self._timers(time.monotonic())       # the request (and the companion's heartbeat) go out now

    def _use_hover(self, a: ph.UseHover) -> None:
        self.hover = a.value
        self.mav.param_request_read_send(self.target[0], self.target[1], MASS_PARAM.encode(), -1)   # once, unawaited
        self.control = ControlStep(self.plan, a.value)
        if self.csv_path is not None and self._csv is None:
            self._csv = FlightCsv(self.csv_path)
        gc.collect()
        gc.freeze()     # start-up objects out of the collector's way: no long pauses once streaming

    def _set_interval(self, a: ph.SetInterval) -> None:
        if a.await_ack:
            self._command(ph.SendCommand(ph.SET_INTERVAL, (a.message_id, a.interval_us)))
        else:
            self.mav.command_long_send(self.target[0], self.target[1], ph.SET_INTERVAL, 0, a.message_id,
                                       a.interval_us, 0, 0, 0, 0, 0)

    def _command(self, a: ph.SendCommand) -> None:
        p = tuple(a.params) + (0.0,) * (7 - len(a.params))
        if a.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and p[0] == 1.0 and self.control is not None \
                and not self.control.started:
            # What the vehicle said before it was asked to arm: flying already (armed, in the air)?
            self._airborne_at_arm = bool(self.armed) and self.landed_state in (mavlink.MAV_LANDED_STATE_IN_AIR,
                                                                               mavlink.MAV_LANDED_STATE_LANDING)
        self.pending[a.command] = (p, time.monotonic(), 1, a.note)
        self.mav.command_long_send(self.target[0], self.target[1], a.command, 0, *p)

    def _send_setpoint(self, sp: Setpoint) -> None:
        self._last_sp = sp
        self.setpoints += 1
        if self.pending:
            now = time.monotonic()
            if self._held is None:
                self._held = now
            if now - self._held < HOLD_FOR_ACK:
                return              # sent once the command is acknowledged (or HOLD_FOR_ACK has passed)
        self._release()

    def _release(self) -> None:
        """Send the answer (held or not) and stop holding."""
        self._held = None
        self._resend()

    def _resend_commands(self) -> None:
        """The commands still unacknowledged, again (not counted as retries: the state came again)."""
        for cmd, (p, _, tries, _) in self.pending.items():
            self.mav.command_long_send(self.target[0], self.target[1], cmd, tries, *p)

    def _resend(self) -> None:
        self._answered_at = time.perf_counter()
        send_frame(self.mav, setpoint_frame(self.mav, self._last_sp, self.target))

    def _send_neutral(self, a: ph.SendNeutral) -> None:
        self._send_setpoint(self.control.neutral(self._last_state, idle=a.idle))

    def _start_mission(self, a: ph.StartMission) -> None:
        state = self._last_state
        # In the air already (a restarted companion, or one taking over a flying vehicle): the ground is the
        # local origin's, not here; the take-off becomes a hold at its altitude above the ground.
        airborne = self._airborne_at_arm
        if airborne:
            self.log(f"the vehicle is in the air ({state.z:.2f} m above the local origin): taking it over there")
        self.control.start(state, airborne=airborne)
        self.epoch["mission_start"] = time.time()
        self.first_mission_usec = state.time_usec

    def _fly(self, a: ph.Fly) -> None:
        c, state = self.control, self._last_state
        landed = None if self.landed_state is None else self.landed_state == _ON_GROUND
        res = c.step(state, landed)
        self._send_setpoint(res.setpoint)
        self.latency_ns.append(time.perf_counter_ns() - self._t_rx)
        c.commit()                  # the state's bookkeeping, after the answer: the vehicle integrates meanwhile
        if res.event is None:
            self.last_mission_usec = state.time_usec
            if self._csv is not None:
                self._csv.write(c.last_row)
            if state.time_usec >= self._eso_due_usec:
                self._send_eso_state(state.time_usec)
        if res.segment != self._seg_last and res.segment < len(self.mission.segments):
            self.log(f"segment {c.segment_name(res.segment)} at t = {c.mission_time(state):.2f} s")
        self._seg_last = res.segment
        if res.event is not None:
            self.epoch["mission_end"] = time.time()
            self._feed(ph.MissionEvent(res.event, c.mission_time(state), c.failure()))

    def _send_eso_state(self, time_usec: int) -> None:
        """The position loop's observers (x, y, z: z1 m, z2 m/s, z3 m/s^2 the total disturbance, u0; disturbance
        z3 times the vehicle's SIH_MASS, the force in N, NaN without it; external the external-force observer's
        estimate times it), as the vehicle sends its attitude loop's, on ADRC_ESO_STATE from this component; the
        vehicle forwards it to its ground stations (PX4's MAVLink forwarding)."""
        self._eso_due_usec = time_usec + ESO_INTERVAL_US
        z1, z2, z3, u0 = (list(v) for v in zip(*self.control.position.telemetry()))
        m = math.nan if self.mass is None else self.mass
        self.mav.adrc_eso_state_send(time_usec, z1, z2, z3, u0, self._law_id, [m * d for d in z3],
                                     [m * d for d in self.control.external_estimate])

    def _resume_laws(self, a: ph.ResumeLaws) -> None:
        self.control.resume(self._last_state)

    def _log(self, a: ph.Log) -> None:
        self.log(a.text)

    def _stop(self, a: ph.Stop) -> None:
        raise _Stop(a.code, a.reason)

    def _heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> FlightResult:
        self._t_start = time.monotonic()
        code, reason = EXIT_FAILED, "not started"
        try:
            self._loop()
        except _Stop as stop:
            code, reason = stop.code, stop.reason
        except KeyboardInterrupt:
            code, reason = EXIT_INTERRUPTED, "interrupted"
        finally:
            if self._csv is not None:
                self._csv.close()
            if self.tlog is not None:
                self.tlog.close()
        return self._result(code, reason)

    def request_stop(self, code: int, reason: str) -> None:
        """Ask the loop to end at its next turn (a signal handler may call this)."""
        self.stop_flag = (code, reason)

    def _loop(self) -> None:
        port = self.conn.port
        recvfrom = port.recvfrom
        feed = self.gate.feed
        self._turn_at = time.monotonic()
        while True:
            if self.stop_flag is not None:
                raise _Stop(*self.stop_flag)
            now = time.monotonic()
            self._timers(now)
            r = None
            if self._spin and self._spin_policy.allowed():
                # In lockstep the next state follows our answer within microseconds: poll for it a moment
                # before sleeping (waking up costs as much as the vehicle's whole period).
                end = time.perf_counter() + LOCKSTEP_SPIN
                while time.perf_counter() < end:
                    r, _, _ = select.select([port], [], [], 0.0)
                    if r:
                        break
                    os.sched_yield()          # the core to any other runnable process meanwhile
            if not r:
                r, _, _ = select.select([port], [], [], 0.05)
            woke, t_rx = time.monotonic(), time.perf_counter_ns()    # t_rx: when this turn's datagrams were there
            gap, self._turn_at = woke - self._turn_at, woke
            if gap > STALL_GAP:             # this process did not run meanwhile (stopped, starved)
                self._timers(woke)          # the watchdog first: feedback lost while stopped is lost
                self._drain_backlog(port, gap)
                continue
            if not r:
                self._spin = False     # nothing for 50 ms: not lockstep now (a stalled or dead vehicle)
                continue
            batch = []
            while len(batch) < _BATCH_MAX:
                try:
                    data, addr = recvfrom(_UDP_MAX)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break          # e.g. an ICMP port-unreachable reported on the socket
                if self.vehicle_addr is not None and addr != self.vehicle_addr:
                    if not self.foreign:
                        self.log(f"ignoring datagrams from {addr[0]}:{addr[1]}: not the vehicle's address "
                                 f"{self.vehicle_addr[0]}:{self.vehicle_addr[1]}")
                    self.foreign += 1
                    continue
                self._rx_addr = addr
                got = feed(data, addr)
                if self.target is None and got:
                    self._ask_heartbeat(got, addr)
                batch.extend(got)
            if not batch:
                continue
            # Of the states queued since the last turn only the newest is answered: the others are stale (the
            # companion was stopped, or slow), and a set-point for them would be replayed history.
            newest = max((i for i, m in enumerate(batch) if m.get_msgId() == _ODOMETRY), default=-1)
            if newest >= 0:
                # Judged on states only: a real-time vehicle's other streams of the period come right after our
                # answer too, and would make the client poll through every period that carries them.
                self._spin = t_rx * 1e-9 - self._answered_at < self._lockstep_gap
            stalled = False
            for i, msg in enumerate(batch):
                if self.tlog is not None:
                    self.tlog.write(msg)
                if not stalled and time.perf_counter_ns() - t_rx > _STALL_GAP_NS:
                    # Stopped within this turn (while it read, or between its messages): what is left of the batch
                    # is history.  The watchdog judges the gap before any of it is handled (a failsafe's mode
                    # change in it answers the lost feedback; it is not another client), its states are not
                    # answered, and the next turn drains what queued meanwhile (_drain_backlog).
                    stalled = True
                    self._timers(time.monotonic())
                    self._turn_at = -math.inf
                if msg.get_msgId() == _ODOMETRY and (stalled or i < newest):
                    self.stale_states += 1
                    continue
                self._handle(msg, t_rx)
            if self.tlog is not None:
                self.tlog.commit()     # after the answer: the vehicle integrates meanwhile

    def _ask_heartbeat(self, msgs, addr) -> None:
        """Before the vehicle is found: an autopilot's stream (PX4 streams on an onboard link from boot) is answered
        with MAV_CMD_REQUEST_MESSAGE for its HEARTBEAT, so the companion does not wait up to a second for the 1 Hz
        one.  Asked once per address, of at most a few addresses (a flood of strangers gets no answers)."""
        if addr in self._asked or len(self._asked) >= _ASK_MAX:
            return
        m = next((m for m in msgs if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                  and m.get_msgId() != mavlink.MAVLINK_MSG_ID_HEARTBEAT), None)
        if m is None:
            return
        self._asked.add(addr)
        conn = self.conn

        def ask():
            self.mav.command_long_send(m.get_srcSystem(), m.get_srcComponent(), mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                       mavlink.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
        if not hasattr(conn, "clients"):
            ask()                       # a link with one destination (udpout)
            return
        saved = conn.clients, conn.clients_last_alive
        conn.clients, conn.clients_last_alive = {addr}, {addr: time.time()}    # this one datagram to that address
        try:
            ask()
        finally:
            conn.clients, conn.clients_last_alive = saved

    def _drain_backlog(self, port, gap: float) -> None:
        """After a stall: read everything queued meanwhile and answer none of it.  Every state in the socket is
        older than the stall, so the vehicle gets no set-point for the past (it would be thrown by one);
        the other messages (modes, acknowledgements) are handled in order, so what the vehicle said last
        stands.  The next state to arrive is answered as usual (what a flood leaves after STALL_GAP of reading is
        the loop's: of a batch it answers the newest state only)."""
        recvfrom, feed = port.recvfrom, self.gate.feed
        dropped = 0
        until = time.monotonic() + STALL_GAP      # a flood faster than it is read must not hold the loop here
        while time.monotonic() < until:
            try:
                data, addr = recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError, OSError):
                break
            if self.vehicle_addr is not None and addr != self.vehicle_addr:
                self.foreign += 1
                continue
            for msg in feed(data, addr):
                if self.tlog is not None:
                    self.tlog.write(msg)
                if msg.get_msgId() == _ODOMETRY:
                    dropped += 1
                else:
                    self._handle(msg, time.perf_counter_ns())
        self.stale_states += dropped
        self._spin = False
        if dropped:
            self.log(f"stalled {gap * 1e3:.0f} ms: {dropped} states queued meanwhile left unanswered")

    def _timers(self, now: float) -> None:
        opts = self.opts
        phase = self.ph.phase
        if phase == "heartbeat":
            if now - self._t_start > opts.heartbeat_timeout:
                raise _Stop(EXIT_USAGE, f"no HEARTBEAT from a vehicle on {self.url or 'the link'} "
                                        f"within {opts.heartbeat_timeout:g} s")
            return
        if now >= self._hb_next:
            self._heartbeat()
            self._hb_next = now + 1.0
        if phase == "params":
            sent, tries = self._param_sent
            if now - sent > opts.command_timeout:
                if tries >= opts.command_retries:
                    raise _Stop(EXIT_FAILED, f"the vehicle does not answer PARAM_REQUEST_READ {self._param}")
                self.mav.param_request_read_send(self.target[0], self.target[1], self._param.encode(), -1)
                self._param_sent = (now, tries + 1)
        for cmd, (p, sent, tries, note) in list(self.pending.items()):
            if now - sent > opts.command_timeout:
                if tries >= opts.command_retries:
                    name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
                    raise _Stop(EXIT_FAILED, f"no COMMAND_ACK for {name}{note} after {tries} tries")
                self.pending[cmd] = (p, now, tries + 1, note)
                self.mav.command_long_send(self.target[0], self.target[1], cmd, tries, *p)
        if self._held is not None and now - self._held >= HOLD_FOR_ACK and self._last_sp is not None:
            self._release()            # no acknowledgement in time: do not starve the vehicle of set-points
        # Feedback watchdog (wall clock: in lockstep the vehicle's clock stops with the link).
        if self._last_state_wall is not None and not self.ph.lost:
            gap = now - self._last_state_wall
            if gap > opts.feedback_timeout:
                self._feed(ph.FeedbackLost(gap, self._mission_time()))
                if self.ph.lost:
                    self._lost_since = now
        if self.ph.lost and now - self._lost_since > opts.resume_timeout:
            raise _Stop(EXIT_FEEDBACK_LOST, f"feedback lost and not back within {opts.resume_timeout:g} s")
        if now >= self._flush_next:
            self._flush_next = now + 0.25      # a killed process leaves at most this much unwritten
            if self._csv is not None:
                self._csv.flush()
            if self.tlog is not None:
                self.tlog.flush()
        if self.on_status is not None and now >= self._status_next:
            self._status_next = now + self.opts.status_period
            self.on_status(self.status())

    def _mission_time(self) -> float | None:
        c = self.control
        if c is not None and c.started and self._last_state is not None:
            return c.mission_time(self._last_state)
        return None

    def status(self) -> dict:
        c = self.control
        st = {"phase": self.ph.phase, "mode": self.mode_text,
              "armed": self.armed, "states": self.states}
        if c is not None and c.started and self._last_state is not None:
            st["t"] = round(c.mission_time(self._last_state), 3)
            st["segment"] = c.segment_name(self._seg_last)
            r = c.last_row
            if r is not None:
                st["error"] = round(math.sqrt((r[3] - r[7]) ** 2 + (r[4] - r[8]) ** 2 + (r[5] - r[9]) ** 2), 4)
                st["position"] = [round(r[7], 3), round(r[8], 3), round(r[9], 3)]
        return st

    # -- what the vehicle says -> events ------------------------------------------------------------
    def _handle(self, msg, t_rx: int) -> None:
        if msg.get_msgId() == _ODOMETRY:
            if self.target is not None and msg.get_srcSystem() == self.target[0]:
                self._on_state(msg, t_rx)
            return
        name = msg.get_type()
        if name == "HEARTBEAT":
            self._on_heartbeat(msg)
            return
        if self.target is None or (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(self.target):
            return   # only the vehicle's autopilot answers commands and parameters (as MAVSDK matches ACKs)
        if name == "COMMAND_ACK":
            self._on_ack(msg)
        elif name == "PARAM_VALUE":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            pid = pid.rstrip("\x00")
            if pid == self._param:
                self._feed(ph.HoverParam(float(msg.param_value)))
            elif pid == MASS_PARAM and 0 < msg.param_value < math.inf:
                self.mass = float(msg.param_value)
        elif name == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif name == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self._feed(ph.VehicleText(text.rstrip("\x00")))

    def _on_heartbeat(self, msg) -> None:
        comp = msg.get_srcComponent()
        if self.target is None:
            if (comp != mavlink.MAV_COMP_ID_AUTOPILOT1 or msg.type in _NOT_AUTOPILOTS
                    or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID):
                return  # not an autopilot (a GCS, a companion, a gimbal, ...)
            self._feed(ph.VehicleFound(msg.get_srcSystem(), comp, msg.type, msg.autopilot))
        if (msg.get_srcSystem(), comp) != self.target:
            return
        custom = msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        main, sub = decode_custom_mode(msg.custom_mode) if custom else (0, 0)
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        name = mode_name(main, sub)
        if main != self.main_mode or armed != self.armed:
            self.mode_history.append(f"{name}{' armed' if armed else ''}")
        self.main_mode, self.armed, self.mode_text = main, armed, name
        self._feed(ph.ModeSeen(main, armed, name))

    def _on_ack(self, msg) -> None:
        if msg.command not in self.pending:
            return
        self._feed(ph.Ack(msg.command, msg.result))
        for cmd in [c for c in self.pending if c not in self.ph.awaiting]:
            del self.pending[cmd]          # answered: no more retries
        if self._held is not None and not self.pending and self._last_sp is not None:
            self._release()

    def _on_state(self, msg, t_rx: int) -> None:
        try:
            state = decode_odometry(msg)
        except ValueError:
            return   # a quaternion with no direction: not a state
        last = self._last_state
        if last is not None and state.time_usec <= last.time_usec:
            if state.time_usec == last.time_usec and self._held is not None:
                self._resend_commands()   # the command or its acknowledgement was lost: the answer still waits
            elif state.time_usec == last.time_usec and self._last_sp is not None:
                self._resend()         # the same state again (the set-point was lost): the same answer
            else:
                self.stale_states += 1      # out of order: older than one already answered
            return
        now = time.monotonic()
        self._last_state = state
        self._t_rx = t_rx
        if self.ph.lost:
            self._feed(ph.FeedbackBack(now - self._lost_since))
            self._lost_since = None
        self._last_state_wall = now
        self.states += 1
        self._feed(State(state.time_usec))

    # -- the result --------------------------------------------------------------------------------
    def _result(self, code: int, reason: str) -> FlightResult:
        c = self.control
        T = self.params.T
        metrics = c.metrics() if c is not None else flight_metrics([], T)
        t_off = 0.0
        if self.first_mission_usec is not None and self.last_mission_usec is not None:
            t_off = (self.last_mission_usec - self.first_mission_usec) * 1e-6 + T
            t_off -= add_up(g["vehicle_s"] for g in c.gaps) if c is not None else 0.0  # not in control then
        info = {
            "vehicle": {"system": self.target[0] if self.target else None, "type": self.vehicle_type,
                        "MPC_THR_HOVER": self.hover, MASS_PARAM: self.mass},
            "experiment": self.mission.experiment, "T": T,
            "states_received": self.states, "setpoints_sent": self.setpoints,
            "segments": c.outcomes if c else [],
            "saturated_steps": c.saturated_steps if c else 0, "thrust_clamped": c.clamped if c else 0,
            "rejected_inbound": dict(self.gate.rejected), "signed": self.signing is not None,
            "foreign_datagrams": self.foreign, "stale_states": self.stale_states,
            "gaps": c.gaps if c else [],
            "latency_us": percentiles(sorted(self.latency_ns)), "modes": self.mode_history[-20:],
            "wall_time": time.monotonic() - self._t_start, "epoch": dict(self.epoch, end=time.time()),
        }
        return FlightResult(code, reason, code == EXIT_OK, self.mission.name, self.params.position.controller,
                            metrics, t_off, info)
