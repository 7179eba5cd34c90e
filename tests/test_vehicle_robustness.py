"""Hostile input on the wire: rejected and counted, warned about at most once a second, never a crash or a
state change; the flight goes on."""
from __future__ import annotations

import math
import os
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs import dialect
from mavlink_defs.px4 import FORCE_MAGIC, MainMode, custom_mode
from sim_bridge.harness import Client, Pilot, VehicleProcess, free_udp_port

mod = dialect.load()
ACCEPTED, ARMED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _frames():
    mav = mod.MAVLink(None, 255, 190)
    good = lambda **kw: mod.MAVLink_set_attitude_target_message(0, kw.get("ts", 1), 1, 7, kw.get("q", [1.0, 0, 0, 0]),
                                                                0.0, 0.0, 0.0, kw.get("thrust", 0.05))
    bad_crc = bytearray(good().pack(mav))
    bad_crc[-2] ^= 0x55
    unknown = bytearray(good().pack(mav))
    unknown[7:10] = b"\x42\x42\x42"
    arm_other = mod.MAVLink_command_long_message(9, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE_MAGIC,
                                                0, 0, 0, 0, 0)
    inf_cmd = mod.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, math.inf, 0, 0, 0, 0, 0)
    return {
        "garbage": os.urandom(40).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00"),
        "bad_crc": bytes(bad_crc),
        "unknown_id": bytes(unknown),
        "other_target": bytes(good(ts=9).pack(mav)) + bytes(arm_other.pack(mav)),
        "nan": bytes(good(thrust=math.nan).pack(mav)),
        "inf": bytes(inf_cmd.pack(mav)),
        "unnormalized": bytes(good(q=[0.5, 0.0, 0.0, 0.0]).pack(mav)),
        "thrust_range": bytes(good(thrust=1.5).pack(mav)),
    }


def test_hostile_datagrams_during_a_lockstep_flight():
    po, pg = free_udp_port(), free_udp_port()
    c, g = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "paper", "--lockstep",
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert c.wait("HEARTBEAT", 5) and g.wait("HEARTBEAT", 5)
        hover = c.param_get("MPC_THR_HOVER").param_value
        assert c.set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000).result == ACCEPTED
        p = Pilot(c)
        level = lambda m: (0.0, 0.0, 0.0, hover)
        p.fly(level, periods=30)
        assert p.set_mode(level, MainMode.OFFBOARD).result == ACCEPTED and p.arm(level).result == ACCEPTED
        p.fly(level, periods=20)
        z0 = p.odom.z
        bad = _frames()
        sent = 0
        p.msgs.clear()
        t_end = time.monotonic() + 1.5
        target = vp.ready["offboard"]
        while time.monotonic() < t_end:       # hostile traffic interleaved with a correct companion
            for data in bad.values():
                attacker.sendto(data, target)
                sent += 1
            p.fly(level, periods=5)
        # The flight went on: still armed, OFFBOARD, hovering where it was, time advancing.
        beats = p.of_type("HEARTBEAT")
        assert beats and all(b.base_mode & ARMED and b.custom_mode == custom_mode(MainMode.OFFBOARD) for b in beats)
        assert abs(p.odom.z - z0) < 1e-3
        assert vp.proc.poll() is None
        # Counted: SYS_STATUS errors_comm and its split (framing, other target, values, unknown).
        c.set_interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 5000)
        st = p.fly(level, periods=50, until=lambda m: m.get_type() == "SYS_STATUS" and m.errors_comm >= sent)
        assert st is not None
        rounds = sent // len(bad)
        assert st.errors_count2 >= 2 * rounds                        # another target system (2 per round)
        assert st.errors_count3 >= 4 * rounds                        # NaN, Inf, unnormalized q, thrust
        assert st.errors_count1 >= 2 * rounds                        # garbage, bad CRC
        assert st.errors_count4 >= rounds                            # unknown id
        # Warned, but at most once a second.
        warn = [m for m in p.msgs if m.get_type() == "STATUSTEXT" and m.text.startswith("Rejected")]
        assert 1 <= len(warn) <= 3
        assert all(m.severity == mavlink.MAV_SEVERITY_WARNING for m in warn)
    finally:
        attacker.close()
        vp.stop()
        c.close()
        g.close()
