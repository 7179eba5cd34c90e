"""Identity, modes, arming and commands of the vehicle as PX4 answers them, over UDP with pymavlink."""
from __future__ import annotations

import time

import pytest

from mavlink_defs.px4 import AutoSubMode, MainMode, base_mode_for, custom_mode, decode_custom_mode
from sim_bridge.harness import Client, VehicleProcess, free_udp_port

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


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
        c.mav.command_long_send(c.target, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0)
        m = c.wait("HEARTBEAT", 0.3, cond)
        if m is not None:
            return m
    raise AssertionError("no matching HEARTBEAT")


def test_ready_line_and_heartbeat_fields(vehicle):
    vp, off, gcs = vehicle
    assert vp.ready["sysid"] == 4                       # instance 3 -> system id 4
    for c in (off, gcs):
        hb = _beat(c)
        assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
        assert hb.get_srcSystem() == 4 and hb.get_srcComponent() == 1
        assert hb.base_mode == 29 and hb.custom_mode == 0x03040000 and hb.system_status == 3  # disarmed Hold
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
    gcs.mav.command_int_send(4, 1, 0, 176, 0, 0, 1, MainMode.AUTO, AutoSubMode.LOITER, 0, 0, 0, 0)
    ack = gcs.wait("COMMAND_ACK", 3, lambda m: m.command == 176)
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
    assert not _beat(off).base_mode & 128
    # Stream set-points (level, idle thrust on the ground), then arming is accepted.
    for _ in range(5):
        off.setpoint(0, 0.0, 0.0, 0.0, 0.1)
        time.sleep(0.02)
    assert off.arm().result == ACCEPTED
    hb = _beat(off, lambda m: m.base_mode & 128)
    assert hb.base_mode == 145 and hb.system_status == 4 and hb.custom_mode == custom_mode(MainMode.OFFBOARD)
    assert off.arm().result == ACCEPTED                             # already armed: accepted
    # On the ground: disarm is accepted.
    assert off.arm(False).result == ACCEPTED
    assert not _beat(off, lambda m: not m.base_mode & 128).base_mode & 128


def test_force_arm_and_force_disarm(vehicle):
    _, off, _ = vehicle
    assert off.set_mode(MainMode.OFFBOARD).result == ACCEPTED
    # Let the set-point stream go stale: more than COM_OF_LOSS_T (1 s) of the vehicle's own clock.
    t0 = off.wait("ATTITUDE", 2).time_boot_ms
    assert off.wait("ATTITUDE", 10, lambda m: m.time_boot_ms - t0 > 1200) is not None
    assert off.arm().result == TEMP_REJECTED
    assert off.arm(force=True).result == ACCEPTED                    # 21196: skip the checks
    _beat(off, lambda m: m.base_mode & 128)
    assert off.arm(False, force=True).result == ACCEPTED
    _beat(off, lambda m: not m.base_mode & 128)
    assert off.command(400, 2.0).result == UNSUPPORTED               # param1 neither 0 nor 1
    assert off.set_mode(MainMode.AUTO, AutoSubMode.LOITER).result == ACCEPTED


def test_other_commands(vehicle):
    _, off, _ = vehicle
    assert off.command(183, 1, 1500).result == UNSUPPORTED          # DO_SET_SERVO: not a multicopter thing here
    ack = off.command(512, 148)                                      # REQUEST_MESSAGE AUTOPILOT_VERSION
    assert ack.result == ACCEPTED
    av = off.wait("AUTOPILOT_VERSION", 3)
    assert av.capabilities & 8192 and av.capabilities & 64 and av.capabilities & 16  # MAVLINK2, ATT, BYTEWISE
    assert not av.capabilities & (32 | 4 | 128)                       # no FTP, missions, position targets
    assert (av.flight_sw_version >> 24, (av.flight_sw_version >> 16) & 0xFF) == (1, 15)
    assert off.command(520, 1).result == ACCEPTED                    # legacy capabilities request
    assert off.wait("AUTOPILOT_VERSION", 3) is not None
    assert off.command(519).result == ACCEPTED
    pv = off.wait("PROTOCOL_VERSION", 3)
    assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    assert off.command(512, 242).result == ACCEPTED
    home = off.wait("HOME_POSITION", 3)
    assert home.latitude == round(47.397742 * 1e7) and home.altitude == 488000
    assert off.command(512, 9999).result == DENIED
    assert off.command(511, 9999, 1000).result == FAILED             # unknown stream
    # TIMESYNC request -> answer with our ts1 mirrored
    off.mav.timesync_send(0, 123456789)
    ts = off.wait("TIMESYNC", 3, lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    off.mav.mission_request_list_send(4, 1, 0)
    assert off.wait("MISSION_COUNT", 3).count == 0


def test_command_to_another_system_gets_no_ack(vehicle):
    _, off, _ = vehicle
    off.mav.command_long_send(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert off.wait("COMMAND_ACK", 0.8) is None
    assert not _beat(off).base_mode & 128


def test_several_clients_on_one_link(vehicle):
    """A second client that talks to the offboard link's port is answered too (as PX4: whoever talks back)."""
    from mavlink_defs.connection import connect
    vp, off, _ = vehicle
    host, port = vp.ready["offboard"]
    other = connect(f"udpout:{host}:{port}", source_system=254, source_component=191)
    try:
        other.mav.heartbeat_send(6, 8, 0, 0, 0)                      # a GCS-type heartbeat: now a peer
        other.mav.command_long_send(4, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = other.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.target_system == 254 and ack.result == ACCEPTED
        assert other.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        assert off.wait("HEARTBEAT", 3) is not None                  # the first client still gets everything
    finally:
        other.close()
