"""Fly a mission in one process: the SITL vehicle and the companion's control step, period by period.

The objects a ``launch`` runs in two processes, here in one, in lockstep's
order each control period: the vehicle (:class:`sim_bridge.vehicle.Vehicle`)
latches the period and builds ODOMETRY for time t; the companion's control
step (:class:`companion.offboard.step.ControlStep`) answers with the
SET_ATTITUDE_TARGET stamped t; the vehicle runs its attitude loop and
integrates to t + T.  Both messages are packed and parsed as on the wire
(float32 fields, the vehicle's inbound gate), so only the sockets are missing.
The OFFBOARD entry is the companion's (its pre-arm streaming time, OFFBOARD,
arm).  The flight ends when the mission does (landed, complete, diverged,
land timeout), when the vehicle leaves OFFBOARD or disarms (``taken_over``: a
failsafe or a crash, nobody else is on this link), or after ``max_time``.

It is the quick way to fly a design on the realistic airframe many times
(parameter sweeps, seeded draws), and the reference a lockstep launch of the
same plan reproduces.  With ``hover_as_read`` the companion scales thrust with MPC_THR_HOVER as a
launch's companion has it, a PARAM_VALUE's float32 (0.05 is 0.0500000007): then the flight is the
launch's to the last bit.  Without it, the vehicle's value as it is (thrust off by about 1.5e-8, IAE
by up to about 2e-7 relative on the paper missions).
"""
from __future__ import annotations

from dataclasses import dataclass

from mavlink_defs import adrc_sitl as mavlink

from companion.flightplan import FlightPlan
from companion.offboard.client import COMPANION_COMPID, COMPANION_SYSID
from companion.offboard.phases import ClientOptions
from companion.offboard.step import ControlStep, decode_odometry, setpoint_frame
from mavlink_defs import dialect
from mavlink_defs.gate import InboundGate
from mavlink_defs.px4 import BASE_MODE_CUSTOM, MainMode
from sim_bridge import telemetry
from sim_bridge.config import VehicleConfig
from sim_bridge.experiment import f32
from sim_bridge.vehicle import Vehicle

__all__ = ["InProcessFlight", "fly_mission"]


@dataclass
class InProcessFlight:
    """What an in-process flight did: the companion's record and verdicts, the vehicle's truth."""

    event: str | None          # how the mission ended, or "taken_over" (None: max_time reached first)
    control: ControlStep       # rows (keep_rows), outcomes, metrics(), failure()
    truth: list                # (time_usec, true paper-frame state) per armed period
    vehicle: Vehicle

    @property
    def completed(self) -> bool:
        return self.event in ("landed", "complete") and not self.control.failure()


def fly_mission(flight: FlightPlan, vehicle_cfg: VehicleConfig, max_time: float | None = None,
                hover_as_read: bool = False, noise_seed=None, on_period=None) -> InProcessFlight:
    """Fly ``flight`` on a vehicle configured by ``vehicle_cfg``, in this process; ``hover_as_read``: the
    companion's MPC_THR_HOVER as read over the wire (float32), as in a launch; ``noise_seed``: the flight's
    measurement-noise seed (default the vehicle conditions'); ``on_period(vehicle, control_step)``: called after
    each period of the mission (to record what neither side sends, e.g. the vehicle's drag beside the ESOs)."""
    mod = dialect.load()
    v = Vehicle(vehicle_cfg, flight.control, noise_seed=noise_seed)
    hover = v.params.get("MPC_THR_HOVER")
    c = ControlStep(flight, f32(hover)[0] if hover_as_read else hover, keep_rows=True)
    to_companion = mod.MAVLink(None, v.sysid, v.compid)
    to_vehicle = mod.MAVLink(None, COMPANION_SYSID, COMPANION_COMPID)
    companion_gate = InboundGate(COMPANION_SYSID, COMPANION_COMPID, mod)   # as the companion's client
    gate = InboundGate(v.sysid, v.compid, mod)                             # as the vehicle's link
    truth: list = []
    v.truth_sink = lambda t_us, s: truth.append((t_us, tuple(s)))
    ground = mavlink.MAV_LANDED_STATE_ON_GROUND

    def answer(sp) -> None:
        for m in gate.feed(setpoint_frame(to_vehicle, sp, (v.sysid, v.compid))):
            v.on_setpoint(m)

    def state():
        odom = telemetry.BUILDERS["ODOMETRY"](v, mod)
        (msg,) = companion_gate.feed(bytes(odom.pack(to_companion)))
        return decode_odometry(msg)

    periods = int(round(ClientOptions().prearm_time / v.T))
    for _ in range(periods):                       # stream before asking for OFFBOARD (PX4 v1.14+)
        v.begin_period()
        answer(c.neutral(state(), idle=flight.mission.takes_off))
        v.step()
    for cmd, p in ((mavlink.MAV_CMD_DO_SET_MODE, (float(BASE_MODE_CUSTOM), float(MainMode.OFFBOARD))),
                   (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))):
        result = v.command(cmd, p + (0.0,) * (7 - len(p)))
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"the vehicle refused command {cmd}: {result} ({v.arming_blocker()})")
    limit = None if max_time is None else int(round(max_time / v.T))
    event, k = None, 0
    while limit is None or k < limit:
        v.begin_period()
        s = state()
        if k == 0:
            c.start(s)
        res = c.step(s, v.landed_state() == ground)
        answer(res.setpoint)
        v.step()
        k += 1
        if on_period is not None:
            on_period(v, c)
        if res.event is not None:
            event = res.event
            break
        if not v.armed or v.main != MainMode.OFFBOARD:
            event = "taken_over"    # the vehicle left OFFBOARD or disarmed itself (a failsafe, a crash)
            break
    c.commit()
    return InProcessFlight(event, c, truth, v)
