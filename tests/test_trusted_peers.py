"""Without signing, the companion follows the vehicle it found: spoofed heartbeats and states from another
address, and a second socket on its port, change nothing in the flight (lockstep: to the last digit)."""
from __future__ import annotations

import socket
import time

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs import dialect
from mavlink_defs.connection import free_udp_port
from mavlink_defs.px4 import MainMode, custom_mode
from sim_bridge.harness import child_pids, launch_json, udp_ports


def _mission(tmp_path):
    """A hold long enough that the attack below (1.2 s of sending) ends while it flies: lockstep flies the paper's
    airframe at up to about 40x real time (40 s of hold ended before the attack on such a host; 120 s is 3 s)."""
    p = tmp_path / "hold.yaml"
    p.write_text(yaml.safe_dump({"name": "hold", "profile": "paper", "limits": None,
                                 "segments": [{"type": "hold", "duration": 120.0, "position": [1.0, 1.0, 1.0]}]}))
    return p


def _launch(tmp_path, name, attack=None):
    code, summary, err = launch_json(["--no-plots", "--no-signing", "--out", tmp_path / name, "--gcs-url",
                                      f"udpout:127.0.0.1:{free_udp_port()}", "--mission", _mission(tmp_path)],
                                     attack)
    assert code == 0, err[-3000:]
    return summary, attack is None or "mission starts" in err


def _companion_port(launch_pid: int) -> int:
    """The companion's UDP port (its only socket); the child named adrc-companion (forked), or running
    companion.offboard (ADRC_SITL_SPAWN=exec)."""
    for pid in child_pids(launch_pid):
        if (open(f"/proc/{pid}/comm").read().strip() == "adrc-companion"
                or b"companion.offboard" in open(f"/proc/{pid}/cmdline", "rb").read()):
            return udp_ports(pid)[0]
    raise LookupError("no companion child")


@pytest.mark.slow
def test_spoofed_vehicle_messages_and_a_port_thief_change_nothing(tmp_path):
    clean, _ = _launch(tmp_path, "clean")
    result = {}

    def attack(launch_pid):
        try:
            _attack(launch_pid)
        except BaseException as exc:        # reported by the assertion below
            result["error"] = repr(exc)

    def _attack(launch_pid):
        port = _companion_port(launch_pid)
        thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            thief.bind(("127.0.0.1", port))
            result["thief"] = "bound"
        except OSError as exc:
            result["thief"] = exc.errno
        finally:
            thief.close()
        mod = dialect.load()
        spoof = mod.MAVLink(None, 1, 1)                  # the vehicle's ids, from another address
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for k in range(300):
                if k % 6 == 0:
                    hb = mod.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 129,
                                                       custom_mode(MainMode.POSCTL), mavlink.MAV_STATE_ACTIVE, 3)
                    s.sendto(bytes(hb.pack(spoof)), ("127.0.0.1", port))
                od = mod.MAVLink_odometry_message(int(k * 4e3), 1, 12, 1.0, -1.0, -2.5, [1, 0, 0, 0], 0, 0, 0, 0, 0,
                                                  0, [float("nan")] * 21, [float("nan")] * 21, 0, 0, 0)
                s.sendto(bytes(od.pack(spoof)), ("127.0.0.1", port))
                time.sleep(0.004)
        finally:
            s.close()
        result["sent"] = True

    attacked, started = _launch(tmp_path, "attacked", attack)
    assert started and result.get("sent") and result["thief"] == 98, result        # EADDRINUSE: the port is exclusive
    assert attacked["completed"] and attacked["exit_code"] == 0
    assert attacked["companion"]["foreign_datagrams"] >= 300
    assert attacked["iae"] == clean["iae"]                                     # the flight did not notice
