"""The vehicle as PX4 users' tools see it: MAVSDK (the native ``mavsdk`` wheel) and a QGroundControl-style client.

Real processes and sockets on loopback: one vehicle (realistic profile, lockstep, free-running at 3x
real time: no companion locks it) with its offboard link to MAVSDK and its GCS link to a pymavlink
client, and an x500 (PX4's inner loops) for the velocity and trajectory set-points its built-in loop
previews.  Missions: upload, download, fly, MISSION_ITEM_REACHED per item; offboard position,
velocity and body-rate set-points; arm, take off, land twice; a kill in the take-off; GPS.
"""
from __future__ import annotations

import math
import statistics
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.harness import Client, VehicleProcess, free_udp_port, mavsdk_autopilot

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.info import Info  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate, Offboard, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

HOME = (47.397742, 8.545594)
R_EARTH = 6378137.0
SPEED = 3.0          # sim seconds per wall second


def latlon(north: float, east: float) -> tuple[float, float]:
    lat = HOME[0] + math.degrees(north / R_EARTH)
    lon = HOME[1] + math.degrees(east / (R_EARTH * math.cos(math.radians(HOME[0]))))
    return lat, lon


class Tools:
    def __init__(self, vp, system, gcs):
        self.vp, self.system, self.gcs = vp, system, gcs
        self.action, self.tel, self.mission = Action(system), Telemetry(system), Mission(system)
        self.raw, self.offboard, self.info = MissionRaw(system), Offboard(system), Info(system)

    def until(self, cond, timeout: float, what: str, poll: float = 0.05):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            v = cond()
            if v:
                return v
            time.sleep(poll)
        raise AssertionError(f"timed out waiting for {what}")

    def on_ground_disarmed(self):
        self.until(lambda: not self.tel.armed(), 20, "disarmed")
        self.until(lambda: self.tel.position().relative_altitude_m < 0.05, 10, "on the ground")

    def take_off(self):
        """From the ground, disarmed: armed and taken off to near MIS_TAKEOFF_ALT."""
        self.on_ground_disarmed()
        self.action.arm()
        self.action.takeoff()
        self.until(lambda: self.tel.position().relative_altitude_m > 2.3, 15, "the take-off altitude")

    def caught_up(self):
        """Read the GCS link up to now.  What queued while nobody read it (the previous flight's landing among it)
        takes a loaded host longer than Client.drain's 0.5 s to read, and drain also stops early when the reader is
        descheduled for a millisecond; the answer to a request sent now comes after all of it (one socket, in
        order).  Without it, under load, a test once judged the previous flight's landed telemetry."""
        self.gcs.drain()                # (room in the socket for the answer)
        ack = self.gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, timeout=30)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack

    def stop_and_land(self):
        """From offboard: stopped where it is, out of offboard, landed and disarmed."""
        self.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        self.until(lambda: math.hypot(*self.ned()[1][:2]) < 0.1, 20, "the vehicle stopped")
        self.offboard.stop()
        self.action.land()
        self.on_ground_disarmed()

    def ned(self):
        p = self.tel.position_velocity_ned()
        return (p.position.north_m, p.position.east_m, p.position.down_m), \
            (p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s)


def _tools(tmp_path_factory, profile: str, instance: int):
    cfg = tmp_path_factory.mktemp("px4tools") / "vehicle.yaml"
    # Offboard loss after 5 s of simulated time (PX4's COM_OF_LOSS_T, 1 s by default): at 3x real time the default
    # is a third of a wall second, and a loaded host can starve MAVSDK's set-point stream that long (seen once in
    # a full run: the ramp test's vehicle braked into the failsafe hold mid-measurement).  The failsafe itself is
    # tested in test_companion_stall.py and test_netem.py.
    cfg.write_text(f"freewheel_speed: {SPEED}\nparams:\n  COM_OF_LOSS_T: 5.0\n")
    po, pg = free_udp_port(), free_udp_port()
    gcs = Client(pg)
    gcs.target = instance + 1
    vp = VehicleProcess(["--profile", profile, "--instance", str(instance), "--config", str(cfg),
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        with mavsdk_autopilot(po) as system:
            assert gcs.wait("HEARTBEAT", 5) is not None
            yield Tools(vp, system, gcs)
    finally:
        vp.stop()
        gcs.close()


@pytest.fixture(scope="module")
def tools(tmp_path_factory):
    yield from _tools(tmp_path_factory, "realistic", 7)


@pytest.fixture(scope="module")
def x500_tools(tmp_path_factory):
    """The x500 (PX4's inner loops), whose built-in position loop previews a velocity or trajectory set-point's
    shaped reference (its profile's position_preview)."""
    yield from _tools(tmp_path_factory, "x500", 9)


def test_identity_and_gps(tools):
    ident = tools.info.get_identification()
    assert ident.hardware_uid.strip("0") and ident.hardware_uid.startswith(b"ADRC-SITL".hex())
    assert int(ident.hardware_uid[18:26], 16) == 8            # system id 8 (instance 7)
    gps = tools.until(lambda: (g := tools.tel.gps_info()).fix_type == 3 and g, 5, "a 3D fix")
    assert gps.num_satellites >= 6


def test_arm_takeoff_land_twice(tools):
    for _ in range(2):
        tools.on_ground_disarmed()
        tools.action.arm()
        tools.action.takeoff()
        tools.until(lambda: tools.tel.position().relative_altitude_m > 2.3, 15, "the take-off altitude")
        tools.action.land()
        tools.on_ground_disarmed()      # auto-disarm after landing, then the next arm must be allowed


def test_kill_during_takeoff_then_arm_stays_on_ground(tools):
    tools.on_ground_disarmed()
    tools.action.arm()
    tools.action.takeoff()
    tools.until(lambda: tools.tel.position().relative_altitude_m > 0.3, 10, "leaving the ground")
    tools.action.kill()
    tools.on_ground_disarmed()
    tools.action.arm()                  # a plain arm after the kill: not back into TAKEOFF
    time.sleep(2.0 / SPEED * 2)
    assert tools.tel.armed() and tools.tel.position().relative_altitude_m < 0.05
    tools.action.disarm()


def _mission_items():
    items = []
    lat, lon = latlon(0, 0)
    items.append(MissionItem(lat, lon, 3.0, is_fly_through=False, vehicle_action=MissionItem.VehicleAction.TAKEOFF))
    for n, e in ((4.0, 0.0), (4.0, 4.0), (0.0, 4.0)):
        lat, lon = latlon(n, e)
        items.append(MissionItem(lat, lon, 3.0, is_fly_through=False, acceptance_radius_m=0.5))
    lat, lon = latlon(0, 0)
    items.append(MissionItem(lat, lon, 3.0, vehicle_action=MissionItem.VehicleAction.LAND))
    return items


def test_mission_upload_download_and_fly(tools):
    tools.on_ground_disarmed()
    items = _mission_items()
    tools.mission.upload_mission(MissionPlan(items))
    back = tools.mission.download_mission().mission_items
    assert len(back) == len(items)
    for a, b in zip(items, back):
        assert (round(b.latitude_deg, 7), round(b.longitude_deg, 7)) == (round(a.latitude_deg, 7),
                                                                          round(a.longitude_deg, 7))
        assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m) and b.vehicle_action == a.vehicle_action
    raw = tools.raw.download_mission()
    assert [it.seq for it in raw] == list(range(len(raw)))
    assert raw[0].command == mavlink.MAV_CMD_NAV_TAKEOFF and raw[-1].command == mavlink.MAV_CMD_NAV_LAND
    # Fly it; a GCS sees MISSION_ITEM_REACHED for every item, in order.
    gcs = tools.gcs
    gcs.drain()
    tools.action.arm()
    tools.mission.start_mission()
    reached = []
    deadline = time.monotonic() + 60
    while len(reached) < len(raw) and time.monotonic() < deadline:
        m = gcs.wait("MISSION_ITEM_REACHED", 1.0)
        if m is not None and (not reached or m.seq != reached[-1]):
            reached.append(m.seq)
            if m.seq in (1, 2, 3):       # a waypoint: the vehicle is there (acceptance radius 0.5 m)
                n, e = ((4, 0), (4, 4), (0, 4))[m.seq - 1]
                (pn, pe, _), _ = tools.ned()
                assert math.hypot(pn - n, pe - e) < 0.6
    assert reached == list(range(len(raw)))
    tools.until(tools.mission.is_mission_finished, 2, "MAVSDK to see the mission finished")
    tools.on_ground_disarmed()


def test_offboard_position_velocity_and_rates(tools):
    tools.take_off()
    off = tools.offboard
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.5, 0.0))
    off.start()
    target = (2.0, -1.0, -3.0)
    off.set_position_ned(PositionNedYaw(*target, 0.0))

    def near():
        p, _ = tools.ned()
        return math.dist(p, target) < 0.1
    tools.until(near, 40, "the position set-point within 0.1 m")
    # Velocity: 0.5 m/s north, held, then stop; measured velocity within 0.1 m/s once it has accelerated.
    off.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
    time.sleep(4.0 / SPEED)
    samples = []
    for _ in range(10):
        samples.append(tools.ned()[1])
        time.sleep(0.1)
    vn = sum(s[0] for s in samples) / len(samples)
    ve = sum(s[1] for s in samples) / len(samples)
    assert abs(vn - 0.5) < 0.1 and abs(ve) < 0.1, samples
    off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    tools.until(lambda: math.hypot(*tools.ned()[1][:2]) < 0.1, 20, "the vehicle stopped")
    # Body rates: yaw at 10 deg/s at hover thrust turns the vehicle the right way.
    yaw0 = tools.tel.attitude_euler().yaw_deg
    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 10.0, 0.5))
    time.sleep(2.0 / SPEED)
    turned = (tools.tel.attitude_euler().yaw_deg - yaw0 + 180.0) % 360.0 - 180.0
    assert turned > 3.0
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.5, 0.0))
    time.sleep(1.0)
    off.stop()
    tools.action.land()
    tools.on_ground_disarmed()


def _velocity_ramp(tools, speed_tol: float = 0.01):
    """MAVSDK's set_velocity_ned 0.5 m/s north after a take-off: from the period the reference reaches that
    velocity (at MPC_ACC_HOR), 4 s of simulated time for the loop to settle, then 2 s measured on the vehicle's
    clock (however loaded the host): the reference (POSITION_TARGET_LOCAL_NED) against the vehicle
    (LOCAL_POSITION_NED) of the same period, GCS link; the reference's speed within ``speed_tol`` (the shaper
    matches the velocity within a period of MPC_ACC_HOR).  (lags, what was seen)."""
    tools.take_off()
    off = tools.offboard
    off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    off.start()
    off.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
    gcs = tools.gcs
    tools.caught_up()
    reached = gcs.wait("POSITION_TARGET_LOCAL_NED", 60, lambda m: m.vx >= 0.49)
    assert reached is not None, "the reference never reached the commanded velocity"
    start = reached.time_boot_ms - 2000
    gcs.wait("LOCAL_POSITION_NED", 60, lambda m: m.time_boot_ms > start + 6000)
    targets, positions, target_speeds = {}, {}, []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and max(positions, default=0) < start + 8000:
        m = gcs.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "POSITION_TARGET_LOCAL_NED":
            targets[m.time_boot_ms] = (m.x, m.y, m.z)
            target_speeds.append(m.vx)
        elif m.get_type() == "LOCAL_POSITION_NED":
            positions[m.time_boot_ms] = ((m.x, m.y, m.z), m.vx)
    both = sorted(set(targets) & set(positions))
    assert len(both) >= 10, (len(targets), len(positions))
    lags = [math.dist(targets[t], positions[t][0]) for t in both]
    seen = [(t, round(positions[t][1], 3), round(lag, 4)) for t, lag in zip(both, lags)]
    tools.stop_and_land()
    # The reference moves at the commanded speed (the shaper adds no lag of its own) ...
    t0, t1 = both[0], both[-1]
    assert (targets[t1][0] - targets[t0][0]) / ((t1 - t0) * 1e-3) == pytest.approx(0.5, abs=0.02), seen
    # ... and reports that velocity as PX4 reports its trajectory set-point's (POSITION_TARGET_LOCAL_NED vx).
    assert all(vx == pytest.approx(0.5, abs=speed_tol) for vx in target_speeds), target_speeds
    return lags, seen


def test_the_realistic_vehicle_follows_a_velocity_ramp_within_5_cm_with_its_previewing_loop(tools):
    """On the realistic profile the built-in GPC previews the velocity set-point's jerk-limited ramp
    (MPC_JERK_MAX 1 m/s^3): every lag of the 2 s measured within 5 cm (0.24 m without the preview, README).  Its
    velocity ripples (about +-0.06 m/s), which the lag's spread bounds."""
    lags, seen = _velocity_ramp(tools)
    print(f"realistic velocity ramp: lag median {statistics.median(lags):.4f} m, max {max(lags):.4f} m")
    assert max(lags) <= 0.05 and max(lags) - min(lags) <= 0.05, seen


def _moving_position(tools):
    """MAVSDK's set_position_velocity_ned, a trajectory set-point: a position moving north at 0.5 m/s with that
    velocity, sent as the vehicle's clock advances (each LOCAL_POSITION_NED of the GCS link answered with the
    path's point at its time); from 5 s on (past the reference's acceleration at MPC_ACC_HOR and the settling):
    (distances to the path's point, how far behind it, speeds, what was seen, distances to the reference the
    vehicle reports flying in the same period: POSITION_TARGET_LOCAL_NED)."""
    tools.take_off()
    # MAVSDK keeps the last of each stream: its LOCAL_POSITION_NED can be a period older than the altitude
    # take_off waited for (seen once under load: 2.292 m, still climbing), so wait for it to say so too.
    n0, e0, d0 = tools.until(lambda: (p := tools.ned()[0])[2] < -2.3 and p, 5, "the take-off altitude in NED")
    off, gcs = tools.offboard, tools.gcs
    off.set_position_velocity_ned(PositionNedYaw(n0, e0, d0, 0.0), VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    off.start()
    tools.caught_up()
    errors, behind, speeds, targets, positions, events, modes = [], [], [], {}, {}, [], []
    start = gcs.wait("LOCAL_POSITION_NED", 5).time_boot_ms
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        m = gcs.recv(1.0)
        if m is None:
            continue
        if m.get_type() == "POSITION_TARGET_LOCAL_NED":
            targets[m.time_boot_ms] = (m.x, m.y, m.z)
        elif m.get_type() == "STATUSTEXT":
            events.append(m.text)
        elif m.get_type() == "HEARTBEAT" and (not modes or modes[-1] != m.custom_mode):
            modes.append(m.custom_mode)
        if m.get_type() != "LOCAL_POSITION_NED":
            continue
        s = (m.time_boot_ms - start) * 1e-3
        if s > 10.0:
            break
        off.set_position_velocity_ned(PositionNedYaw(n0 + 0.5 * s, e0, d0, 0.0), VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
        if s > 5.0:
            errors.append(math.dist((m.x, m.y, m.z), (n0 + 0.5 * s, e0, d0)))
            behind.append(n0 + 0.5 * s - m.x)
            speeds.append(m.vx)
            positions[m.time_boot_ms] = (m.x, m.y, m.z)
    tools.stop_and_land()
    seen = [round(e, 3) for e in errors]
    assert len(errors) >= 20, len(errors)
    # The median speed: after a set-point a starved host held, the vehicle catches up at 1.3-1.5 m/s for a while.
    assert statistics.median(speeds) == pytest.approx(0.5, abs=0.05), (speeds, events, modes,
                                                                       sorted(targets.items())[:5])
    to_reference = [math.dist(targets[t], positions[t]) for t in sorted(set(targets) & set(positions))]
    return errors, behind, seen, to_reference


def test_the_realistic_vehicle_follows_a_moving_position_with_its_previewing_loop(tools):
    """On the realistic profile the previewing loop keeps the vehicle near the reference it flies, whose velocity
    reaches the path's at MPC_ACC_HOR (0.011-0.037 m from the path's point measured; 0.22-0.29 m behind it without
    the preview, README).  The path's point is judged loosely, as on the x500 (below): a loaded host delays
    MAVSDK's set-points, and the reference with them."""
    errors, _, seen, to_reference = _moving_position(tools)
    print(f"realistic moving position: error median {statistics.median(errors):.4f} m, max {max(errors):.4f} m; "
          f"to its reference median {statistics.median(to_reference):.4f} m")
    assert len(to_reference) >= 10 and statistics.median(to_reference) <= 0.1, to_reference
    assert statistics.median(errors) <= 0.15, seen


def test_qgc_style_sequence(tools):
    """What QGroundControl's initial connection does, on the GCS link, and a mission upload as it sends one."""
    gcs = tools.gcs
    gcs.drain()
    gcs.mav.param_request_list_send(8, 1)
    names = set()
    deadline = time.monotonic() + 5
    count = None
    while time.monotonic() < deadline and (count is None or len(names) < count):
        m = gcs.wait("PARAM_VALUE", 1.0)
        if m is not None:
            count = m.param_count
            names.add(m.param_id)
    assert count and len(names) == count
    for mtype in (0, 1, 2):
        gcs.mav.mission_request_list_send(8, 1, mtype)
        m = gcs.wait("MISSION_COUNT", 3, lambda m, t=mtype: m.mission_type == t)
        assert m is not None
    # Upload two rally points (type 2) the way QGC does: COUNT, answer each MISSION_REQUEST_INT, then ACK.
    gcs.mav.mission_count_send(8, 1, 2, mavlink.MAV_MISSION_TYPE_RALLY)
    for seq in range(2):
        req = gcs.wait("MISSION_REQUEST_INT", 3, lambda m: m.mission_type == mavlink.MAV_MISSION_TYPE_RALLY)
        assert req is not None and req.seq == seq
        lat, lon = latlon(10.0 * seq, 5.0)
        gcs.mav.mission_item_int_send(8, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                      mavlink.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0, 0, 0,
                                      round(lat * 1e7), round(lon * 1e7), 15.0, mavlink.MAV_MISSION_TYPE_RALLY)
    ack = gcs.wait("MISSION_ACK", 3)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_list_send(8, 1, mavlink.MAV_MISSION_TYPE_RALLY)
    assert gcs.wait("MISSION_COUNT", 3, lambda m: m.mission_type == 2).count == 2
    # SYSTEM_TIME and GPS_RAW_INT at their GCS-link rates (1 Hz each), measured on the vehicle's own clock.
    st, gps = [], []
    deadline = time.monotonic() + 6.0 / SPEED + 1.0
    while time.monotonic() < deadline:
        m = gcs.recv(0.2)
        if m is None:
            continue
        if m.get_type() == "SYSTEM_TIME":
            st.append(m.time_boot_ms / 1e3)
        elif m.get_type() == "GPS_RAW_INT":
            gps.append(m.time_usec / 1e6)
            assert m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    for stamps in (st, gps):
        assert len(stamps) >= 4
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        assert all(abs(g - 1.0) < 0.02 for g in gaps), gaps


# The x500's tests last: its vehicle (PX4's inner loops at 3x real time) starts when the first of them needs it,
# after every test of the realistic one.
def test_the_x500_follows_a_velocity_ramp_within_5_cm_with_its_previewing_loop(x500_tools):
    """On the x500: its built-in loop's GPC previews the shaped reference (position_preview), so the vehicle moves
    on the reference, not behind it: every lag of the 2 s measured within 5 cm."""
    lags, seen = _velocity_ramp(x500_tools, speed_tol=0.02)        # MPC_ACC_HOR 3 m/s^2: 0.015 m/s a period
    print(f"x500 velocity ramp: lag median {statistics.median(lags):.4f} m, max {max(lags):.4f} m")
    assert max(lags) <= 0.05, seen


def test_the_x500_follows_a_moving_position_within_5_cm_with_its_previewing_loop(x500_tools):
    """On the x500 the previewing loop keeps the vehicle on the reference it flies: the median distance to it, in
    the same period, within 5 cm (0.007-0.015 m from the path's point measured).  The path's point is judged
    loosely: a loaded host delays MAVSDK's set-points (each moves on by its velocity for at most 0.2 s, then
    holds until the next), and the reference with them (a median 0.09 m from the path seen in a full suite run,
    before they moved on)."""
    errors, _, seen, to_reference = _moving_position(x500_tools)
    print(f"x500 moving position: error median {statistics.median(errors):.4f} m, max {max(errors):.4f} m; "
          f"to its reference median {statistics.median(to_reference):.4f} m")
    assert len(to_reference) >= 10 and statistics.median(to_reference) <= 0.05, to_reference
    assert statistics.median(errors) <= 0.15, seen
