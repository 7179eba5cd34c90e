"""MAVLink 2 signing: key files, the inbound check, and a signed vehicle that a rogue client cannot fly."""
from __future__ import annotations

import hashlib
import math
import os
import socket
import stat
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.keygen import write_key
from mavlink_defs import dialect
from mavlink_defs.gate import InboundGate
from mavlink_defs.px4 import MainMode, custom_mode
from mavlink_defs.signing import (READ_ONLY, SignatureCheck, SigningKeyError, enable_signing, key_from_passphrase,
                                  read_key, signing_timestamp)
from sim_bridge.harness import Client, Pilot, VehicleProcess, free_udp_port, odom_paper

ACCEPTED, ARMED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_MODE_FLAG_SAFETY_ARMED
KEY = bytes(range(32))


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "companion.cli", *argv], capture_output=True, text=True, timeout=60)


# ---------------------------------------------------------------------------------------------- key files

def test_keygen_writes_a_private_key_and_refuses_to_overwrite(tmp_path):
    path = tmp_path / "k"
    p = _cli("keygen", str(path))
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    key = read_key(path)
    assert len(key) == 32
    p = _cli("keygen", str(path))
    assert p.returncode == 2 and "exists; give --force" in p.stderr and read_key(path) == key
    assert _cli("keygen", str(path), "--force").returncode == 0 and read_key(path) != key
    assert _cli("keygen", str(path), "--force", "--passphrase", "hello").returncode == 0
    assert read_key(path) == hashlib.sha256(b"hello").digest() == key_from_passphrase("hello")
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".")]     # no temporary left behind


@pytest.mark.parametrize("content, problem", [
    (None, "not found"), (b"abcd\n", "of 2 bytes"), (b"zz" * 32, "not a signing key file"),
    (b"\xff\xfe" * 40, "not a signing key file"), ("dir", "is a directory")])
def test_a_bad_key_file_is_one_line_and_exit_2_everywhere(tmp_path, content, problem):
    path = tmp_path / "key"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(SigningKeyError, match=problem):
        read_key(path)
    out = tmp_path / "runs"
    for argv in (["vehicle", "--signing-key", str(path)],
                 ["companion", "--mission", "setpoint", "--signing-key", str(path)],
                 ["launch", "--mission", "setpoint", "--out", str(out), "--signing-key", str(path)]):
        p = _cli(*argv)
        assert p.returncode == 2, (argv, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "--signing-key" in lines[0] and problem in lines[0], p.stderr
    assert not out.exists()                # nothing written


def test_signing_flags_exclude_each_other():
    p = _cli("launch", "--mission", "setpoint", "--signing-key", "k", "--no-signing")
    assert p.returncode == 2
    p = _cli("vehicle", "--unsigned-readonly")
    assert p.returncode == 2 and "--unsigned-readonly: only with --signing-key" in p.stderr


# ------------------------------------------------------------------------------------------ the inbound check

def _signed(mav_sysid=1, key=KEY, link_id=3, stamp=None, msg=None):
    mod = dialect.load()
    mav = mod.MAVLink(None, mav_sysid, 1)
    enable_signing(mav, key, link_id)
    if stamp is not None:
        mav.signing.timestamp = stamp
    msg = msg or mod.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    return bytes(msg.pack(mav)), mav


def _gate(check):
    g = InboundGate(None)
    g.signing = check
    return g


def test_a_signed_frame_passes_a_forged_or_replayed_one_does_not():
    check = SignatureCheck(KEY)
    g = _gate(check)
    frame, _ = _signed()
    assert [m.get_type() for m in g.feed(frame)] == ["HEARTBEAT"]
    assert g.feed(frame) == [] and check.why == "replay"                  # the same frame again
    forged = frame[:-1] + bytes([frame[-1] ^ 1])
    assert g.feed(forged) == [] and check.why == "bad signature"
    other, _ = _signed(key=bytes(32))
    assert g.feed(other) == [] and check.why == "bad signature"
    assert g.rejected["bad_signature"] == 3 and g.refused_unsigned["HEARTBEAT"] == 3


def test_a_forged_far_future_stamp_does_not_lock_the_stream_out():
    """pymavlink's check_signature records a stream's timestamp before it checks the signature: one forged
    frame with a far-future stamp would make every genuine frame after it look like a replay."""
    check = SignatureCheck(KEY)
    g = _gate(check)
    now = signing_timestamp()
    genuine, mav = _signed(stamp=now)
    assert g.feed(genuine)
    forged, _ = _signed(key=bytes(32), stamp=now + 10 ** 12)            # same stream, wrong key
    forged = forged[:-13] + genuine[-13:-12] + forged[-12:]               # the genuine link id
    assert g.feed(forged) == []
    nxt = bytes(dialect.load().MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
    assert [m.get_type() for m in g.feed(nxt)] == ["HEARTBEAT"]


def test_unsigned_and_stale_and_foreign_frames_are_refused():
    mod = dialect.load()
    plain = bytes(mod.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mod.MAVLink(None, 1, 1)))
    g = _gate(SignatureCheck(KEY))
    assert g.feed(plain) == []
    assert g.rejected["unsigned"] == 1 and g.rejected["bad_signature"] == 0      # counted as what it is
    assert _gate(SignatureCheck(KEY, READ_ONLY)).feed(plain)             # read-only unsigned, when allowed
    cmd = bytes(mod.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mod.MAVLink(None, 1, 1)))
    assert _gate(SignatureCheck(KEY, READ_ONLY)).feed(cmd) == []          # a command never
    stale, _ = _signed(stamp=signing_timestamp() - 2 * 60 * 100_000)     # a new stream two minutes behind
    assert _gate(SignatureCheck(KEY)).feed(stale) == []
    check = SignatureCheck(KEY, sources={(1, 1)})
    spoof, _ = _signed(mav_sysid=2)
    assert _gate(check).feed(spoof) == [] and check.why == "source"


# ------------------------------------------------------------------------------------- a signed vehicle

def _hover(m):
    """Level, holding 1 m (paper frame z up; ODOMETRY is NED) with a little PD on the hover thrust."""
    z, vz = -m.z, -m.vz
    return (0.0, 0.0, 0.0, min(0.8, max(0.2, 0.5 + 0.1 * (1.0 - z) - 0.15 * vz)))


@pytest.fixture
def signed_vehicle(tmp_path):
    key_path = tmp_path / "key"
    key = write_key(key_path)
    cfg = tmp_path / "vehicle.yaml"
    # A host that stalls the pilot for more than the lockstep timeout sets the vehicle free-running into its
    # offboard failsafe, and the refusals it then reports crowd out the rogue's: 2 s, not 0.3 (a full run of
    # the suite on a busy host stalled it past 0.3 s; another failed there too, its cause not recorded).
    cfg.write_text("lockstep_timeout: 2.0\nfreewheel_speed: 5.0\n")
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    enable_signing(off.mav, key, 1)
    vp = VehicleProcess(["--profile", "realistic", "--lockstep", "--config", cfg, "--signing-key", key_path,
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        yield vp, off, gcs, key
    finally:
        vp.stop()
        off.close()
        gcs.close()


def test_a_rogue_client_cannot_fly_a_signed_vehicle(signed_vehicle):
    vp, c, gcs, key = signed_vehicle
    assert c.wait("HEARTBEAT", 5) is not None
    assert c.set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000).result == ACCEPTED
    p = Pilot(c)
    p.fly(_hover, periods=40)
    assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
    assert p.arm(_hover).result == ACCEPTED
    p.fly(_hover, periods=1600)                                         # up to 1 m, 8 s
    z0 = odom_paper(p.odom)[2]
    assert abs(z0 - 1.0) < 0.1
    # A rogue on the same host, to the vehicle's own port: unsigned commands of every kind.
    vehicle_addr = vp.ready["offboard"]
    mod = dialect.load()
    rogue = mod.MAVLink(None, 42, 1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frames = [
            mod.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
            mod.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0),
            mod.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
            mod.MAVLink_set_mode_message(1, 1, 0),
            mod.MAVLink_param_set_message(1, 1, b"ATT_GPC_LAM", 1e3, mavlink.MAV_PARAM_TYPE_REAL32),
        ] + [mod.MAVLink_set_attitude_target_message(int(p.odom.time_usec // 1000) + k, 1, 1, 7, [1, 0, 0, 0],
                                                     0, 0, 0, 0.0) for k in range(200)]
        for m in frames:
            s.sendto(bytes(m.pack(rogue)), vehicle_addr)
        p.fly(_hover, periods=20)
        # A replay: the pilot's own signed DO_SET_MODE to AUTO_LOITER, accepted once, sent again by the rogue
        # after the pilot went back to OFFBOARD.
        loiter = bytes(mod.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MainMode.AUTO, 3,
                                                        0, 0, 0, 0).pack(c.mav))
        c.conn.write(loiter)
        ack = p.fly(_hover, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == ACCEPTED
        assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
        mark = len(p.msgs)
        s.sendto(loiter, vehicle_addr)
    finally:
        s.close()
    # The refusals are reported at most once a (wall) second: wait for the replay's.
    assert p.fly(_hover, until=lambda m: m.get_type() == "STATUSTEXT" and "(replay)" in m.text, wall_timeout=10)
    hb = p.fly(_hover, periods=600, until=lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & ARMED)
    assert hb is None, "a rogue disarmed the vehicle"
    assert abs(odom_paper(p.odom)[2] - 1.0) < 0.1                      # still holding 1 m
    texts = [m.text for m in p.of_type("STATUSTEXT")]
    assert any(t.startswith("Rejected") and "bad_signature" in t for t in texts), texts
    modes = {m.custom_mode for m in p.msgs[mark:] if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1}
    assert modes == {custom_mode(MainMode.OFFBOARD)}, modes                # the replayed LOITER did nothing
    lam = c.param_get("ATT_GPC_LAM")
    assert lam is not None and lam.param_value < 1.0                    # the rogue PARAM_SET changed nothing
    # The pilot, signed, still commands it.
    assert c.param_set("ATT_GPC_LAM", float(lam.param_value)).param_value == pytest.approx(lam.param_value)
    assert p.set_mode(_hover, MainMode.AUTO, 3).result == ACCEPTED     # AUTO_LOITER
    assert not math.isnan(odom_paper(p.odom)[2])


@pytest.mark.parametrize("signed", [False, True])
def test_a_companion_with_a_key_ignores_an_unsigned_vehicle(tmp_path, signed):
    """A fake PX4 heartbeat on the companion's port: unsigned, the companion never takes it for its vehicle
    (no HEARTBEAT from a vehicle, exit 2); signed with the key, it does (then gives up: the fake never
    answers its parameter request)."""
    key_path = tmp_path / "key"
    key = write_key(key_path)
    port = free_udp_port()
    p = subprocess.Popen([sys.executable, "-m", "companion.cli", "companion", "--mission", "setpoint",
                          "--connect", f"udpin:127.0.0.1:{port}", "--signing-key", str(key_path),
                          "--heartbeat-timeout", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mod = dialect.load()
    fake = mod.MAVLink(None, 1, 1)
    if signed:
        enable_signing(fake, key, 1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        import time
        deadline = time.monotonic() + 30     # the companion ends by itself: no vehicle, or no answer to it
        while time.monotonic() < deadline and p.poll() is None:
            hb = mod.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                               mavlink.MAV_STATE_STANDBY, 3)
            s.sendto(bytes(hb.pack(fake)), ("127.0.0.1", port))
            time.sleep(0.05)
    finally:
        s.close()
        p.terminate()
        out, err = p.communicate(timeout=10)
    found = "vehicle: system 1" in err
    assert found == signed, err
    if not signed:
        assert p.returncode == 2 and "no HEARTBEAT from a vehicle" in err
