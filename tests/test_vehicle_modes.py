"""Identity, modes, arming and commands of the vehicle as PX4 answers them, over UDP with pymavlink."""
from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs.px4 import AutoSubMode, MainMode, base_mode_for, custom_mode, decode_custom_mode
from sim_bridge.harness import Client, VehicleProcess, free_udp_port

ACCEPTED, TEMP_REJECTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED, UNSUPPORTED, FAILED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture(scope="module")
def vehicle():
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "realistic", "--realtime", "--instance", "3",
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    for c in (off, gcs):
        c.target = 4
    try:
        assert off.wait("HEARTBEAT", 5) and gcs.wait("HEARTBEAT", 5)   # learn the vehicle's address
        yield vp, off, gcs
    finally:
        vp.stop()
        off.close()
        gcs.close()


def _beat(c, cond=None):
    """The next HEARTBEAT (matching ``cond``); asks for one at once with REQUEST_MESSAGE(0)."""
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        c.mav.command_long_send(c.target, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                0, 0, 0, 0, 0, 0)
        m = c.wait("HEARTBEAT", 0.3, cond)
        if m is not None:
            return m
    raise AssertionError("no matching HEARTBEAT")


def test_ready_line_and_heartbeat_fields(vehicle):
    vp, off, gcs = vehicle
    assert vp.ready["sysid"] == 4                       # instance 3 -> system id 4
    for c in (off, gcs):
        hb = _beat(c)
        assert (hb.type, hb.autopilot, hb.mavlink_version) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 3)
        assert hb.get_srcSystem() == 4 and hb.get_srcComponent() == 1
        assert hb.base_mode == 29 and hb.custom_mode == 0x03040000  # disarmed Hold
        assert hb.system_status == mavlink.MAV_STATE_STANDBY
        assert decode_custom_mode(hb.custom_mode) == (MainMode.AUTO, AutoSubMode.LOITER)


def test_heartbeat_rate_is_one_hertz(vehicle):
    _, off, _ = vehicle
    assert off.wait("HEARTBEAT", 3) is not None
    t0 = time.monotonic()
    assert off.wait("HEARTBEAT", 3) is not None
    assert 0.7 < time.monotonic() - t0 < 1.4


@pytest.mark.parametrize("main, sub, base", [
    (MainMode.POSCTL, 0, 81), (MainMode.ALTCTL, 0, 81), (MainMode.STABILIZED, 0, 81),
    (MainMode.AUTO, AutoSubMode.LAND, 29), (MainMode.OFFBOARD, 0, 17), (MainMode.AUTO, AutoSubMode.LOITER, 29),
])
def test_mode_changes_are_acked_and_reported(vehicle, main, sub, base):
    _, off, gcs = vehicle
    ack = off.set_mode(main, sub)
    assert ack.result == ACCEPTED and ack.target_system == 255 and ack.target_component == 190
    assert ack.get_srcSystem() == 4 and ack.get_srcComponent() == 1
    want = custom_mode(main, sub)
    hb = _beat(gcs, lambda m: m.custom_mode == want)
    assert hb.base_mode == base == base_mode_for(main, False)


def test_unsupported_auto_mode_is_rejected_with_statustext(vehicle):
    _, off, _ = vehicle
    off.skipped.clear()
    ack = off.set_mode(MainMode.AUTO, AutoSubMode.READY)
    assert ack.result == TEMP_REJECTED
    txt = off.wait("STATUSTEXT", 2, lambda m: "Unsupported auto mode" in m.text)
    assert txt is not None or any(getattr(m, "text", "") == "Unsupported auto mode" for m in off.skipped)
    assert _beat(off).custom_mode == custom_mode(MainMode.AUTO, AutoSubMode.LOITER)   # unchanged


def test_set_mode_message_and_command_int(vehicle):
    _, off, gcs = vehicle
    gcs.mav.set_mode_send(4, 1, custom_mode(MainMode.POSCTL))          # QGC's way
    _beat(gcs, lambda m: m.custom_mode == custom_mode(MainMode.POSCTL))
    gcs.mav.command_int_send(4, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_SET_MODE, 0, 0,
                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.AUTO, AutoSubMode.LOITER, 0, 0, 0, 0)
    ack = gcs.wait("COMMAND_ACK", 3, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == ACCEPTED
    _beat(gcs, lambda m: m.custom_mode == custom_mode(MainMode.AUTO, AutoSubMode.LOITER))


def test_arming_into_offboard_needs_setpoints(vehicle):
    _, off, _ = vehicle
    assert off.set_mode(MainMode.OFFBOARD).result == ACCEPTED      # v1.14+: accepted while disarmed
    off.skipped.clear()
    assert off.arm().result == TEMP_REJECTED
    texts = [m.text for m in off.skipped if m.get_type() == "STATUSTEXT"]
    st = off.wait("STATUSTEXT", 2, lambda m: m.text.startswith("Arming denied"))
    assert st is not None or any(t.startswith("Arming denied") for t in texts)
    assert not _beat(off).base_mode & ARMED
    # Stream set-points (level, idle thrust on the ground), then arming is accepted.
    for _ in range(5):
        off.setpoint(0, 0.0, 0.0, 0.0, 0.1)
        time.sleep(0.02)
    assert off.arm().result == ACCEPTED
    hb = _beat(off, lambda m: m.base_mode & ARMED)
    assert hb.base_mode == 145 and hb.custom_mode == custom_mode(MainMode.OFFBOARD)
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert off.arm().result == ACCEPTED                             # already armed: accepted
    # On the ground: disarm is accepted.
    assert off.arm(False).result == ACCEPTED
    assert not _beat(off, lambda m: not m.base_mode & ARMED).base_mode & ARMED


def test_position_targets_count_as_the_offboard_signal_and_bad_masks_are_named(vehicle):
    """SET_POSITION_TARGET_LOCAL_NED is an offboard set-point like any other (arming into OFFBOARD needs its stream);
    a type_mask the vehicle cannot fly is refused with a STATUSTEXT naming the message and the mask."""
    _, off, _ = vehicle
    assert off.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    time.sleep(1.2)                  # any earlier test's set-points are older than COM_OF_LOSS_T (1 s) now
    off.skipped.clear()
    bad = 0b110111111011          # x and y ignored but z given: a partial position
    off.mav.set_position_target_local_ned_send(0, 4, 1, mavlink.MAV_FRAME_LOCAL_NED, bad, 0, 0, -2, 0, 0, 0,
                                               0, 0, 0, 0, 0)
    st = off.wait("STATUSTEXT", 3, lambda m: "POSITION_TARGET" in m.text)
    assert st is not None and f"0x{bad:04x}" in st.text, st
    assert off.arm().result == TEMP_REJECTED                       # a refused set-point is no signal
    pos_only = 0b110111111000
    for i in range(5):
        off.mav.set_position_target_local_ned_send(i, 4, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_only, 0, 0, 0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.02)
    assert off.arm().result == ACCEPTED
    assert off.arm(False).result == ACCEPTED
    assert not _beat(off, lambda m: not m.base_mode & ARMED).base_mode & ARMED


def test_force_arm_and_force_disarm(vehicle):
    _, off, _ = vehicle
    assert off.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    # Let the set-point stream go stale: more than COM_OF_LOSS_T (1 s) of the vehicle's own clock.
    t0 = off.wait("ATTITUDE", 2).time_boot_ms
    assert off.wait("ATTITUDE", 10, lambda m: m.time_boot_ms - t0 > 1200) is not None
    assert off.arm().result == TEMP_REJECTED
    assert off.arm(force=True).result == ACCEPTED                    # 21196: skip the checks
    _beat(off, lambda m: m.base_mode & ARMED)
    assert off.arm(False, force=True).result == ACCEPTED
    _beat(off, lambda m: not m.base_mode & ARMED)
    assert off.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 2.0).result == UNSUPPORTED   # param1 neither 0 nor 1
    assert off.set_mode(MainMode.AUTO, AutoSubMode.LOITER).result == ACCEPTED


def test_other_commands(vehicle):
    _, off, _ = vehicle
    assert off.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500).result == UNSUPPORTED   # not a multicopter thing here
    ack = off.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ACCEPTED
    av = off.wait("AUTOPILOT_VERSION", 3)
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert av.capabilities & cap
    assert not av.capabilities & (mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                                  | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
    assert bytes(av.uid2).startswith(b"ADRC-SITL") and bytes(av.uid2) != bytes(18)   # per instance (sysid 4)
    assert (av.flight_sw_version >> 24, (av.flight_sw_version >> 16) & 0xFF) == (1, 15)
    assert off.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == ACCEPTED   # the legacy request
    assert off.wait("AUTOPILOT_VERSION", 3) is not None
    assert off.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION).result == ACCEPTED
    pv = off.wait("PROTOCOL_VERSION", 3)
    assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    assert off.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == ACCEPTED
    home = off.wait("HOME_POSITION", 3)
    assert home.latitude == round(47.397742 * 1e7) and home.altitude == 488000
    assert off.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == DENIED
    assert off.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == FAILED   # unknown stream
    # TIMESYNC request -> answer with our ts1 mirrored
    off.mav.timesync_send(0, 123456789)
    ts = off.wait("TIMESYNC", 3, lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    off.mav.mission_request_list_send(4, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert off.wait("MISSION_COUNT", 3).count == 0


def test_command_to_another_system_gets_no_ack(vehicle):
    _, off, _ = vehicle
    off.mav.command_long_send(9, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert off.wait("COMMAND_ACK", 0.8) is None
    assert not _beat(off).base_mode & ARMED


def test_several_clients_on_one_link(vehicle):
    """A second client that talks to the offboard link's port is answered too (as PX4: whoever talks back)."""
    from mavlink_defs.connection import connect
    vp, off, _ = vehicle
    host, port = vp.ready["offboard"]
    other = connect(f"udpout:{host}:{port}", source_system=254, source_component=191)
    try:
        other.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)   # now a peer
        other.mav.command_long_send(4, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                    0, 0, 0, 0, 0, 0)
        ack = other.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.target_system == 254 and ack.result == ACCEPTED
        assert other.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        assert off.wait("HEARTBEAT", 3) is not None                  # the first client still gets everything
    finally:
        other.close()
