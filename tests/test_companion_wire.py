"""Feedback loss between real vehicle and companion processes, through a UDP relay that can cut the link.

The relay sits on the offboard link (vehicle -> relay -> companion and back), parses what passes
with pymavlink, and drops the vehicle's traffic once the vehicle is hovering.  A ground station
on the vehicle's GCS link watches what the vehicle does about it.
"""
from __future__ import annotations

import pathlib
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import yaml

from mavlink_defs.connection import connect, free_udp_port as free_port
from mavlink_defs.gate import InboundGate
from mavlink_defs.px4 import decode_custom_mode, mode_name

ROOT = pathlib.Path(__file__).resolve().parents[1]


class Relay(threading.Thread):
    """UDP relay on the offboard link; cuts the vehicle -> companion direction on request."""

    def __init__(self, companion_port: int, cut_after_hover_states: int = 100, cut_for: float | None = None):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.companion = ("127.0.0.1", companion_port)
        self.vehicle = None
        self.gate = InboundGate(None)
        self.hover_states = 0
        self.cut_after = cut_after_hover_states
        self.cut_for = cut_for
        self.cut_at = None
        self.setpoints_after_cut = 0
        self.stop = threading.Event()

    @property
    def cutting(self) -> bool:
        if self.cut_at is None:
            return False
        return self.cut_for is None or time.monotonic() - self.cut_at < self.cut_for

    def run(self):
        while not self.stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if not r:
                continue
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:
                continue
            if addr == self.companion:
                if self.cut_at is not None and any(m.get_type() == "SET_ATTITUDE_TARGET"
                                                   for m in self.gate.feed(data)):
                    if self.cutting:
                        self.setpoints_after_cut += 1
                if self.vehicle is not None:
                    self.sock.sendto(data, self.vehicle)
                continue
            self.vehicle = addr
            if self.cut_at is None:
                for m in self.gate.feed(data):
                    if m.get_type() == "ODOMETRY" and -m.z > 1.4:
                        self.hover_states += 1
                if self.hover_states >= self.cut_after:
                    self.cut_at = time.monotonic()
            if not self.cutting:
                self.sock.sendto(data, self.companion)

    def close(self):
        self.stop.set()
        self.join(2)
        self.sock.close()


class GroundStation(threading.Thread):
    """Records the vehicle's mode, armed state, landed state and STATUSTEXTs from its GCS link."""

    def __init__(self):
        super().__init__(daemon=True)
        self.port = free_port()
        self.conn = connect(f"udpin:127.0.0.1:{self.port}", source_system=255, source_component=190)
        self.modes: list[str] = []
        self.armed = None
        self.landed_state = None
        self.texts: list[str] = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                name = mode_name(*decode_custom_mode(m.custom_mode))
                if not self.modes or self.modes[-1] != name:
                    self.modes.append(name)
                self.armed = bool(m.base_mode & 128)
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "STATUSTEXT":
                self.texts.append(m.text)

    def close(self):
        self.stop.set()
        self.join(2)
        self.conn.close()


def _proc(argv, **kw):
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *argv], cwd=ROOT, text=True, **kw)


def _end(p):
    if p is not None and p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture
def rig(tmp_path):
    """vehicle (realistic, lockstep, quick failsafe) + relay + ground station; companion started by the test."""
    made = {}

    def start(mission: dict, com_fail_act_t: float, cut_for: float | None, feedback_timeout: float):
        params = tmp_path / "params.yaml"
        params.write_text(yaml.safe_dump({"attitude": {"gpc": {"lam": 1.0e-4}}}))
        cfg = tmp_path / "vehicle.yaml"
        cfg.write_text(yaml.safe_dump({
            "lockstep_timeout": 0.2, "freewheel_speed": 10.0,
            "params": {"COM_OF_LOSS_T": 0.3, "COM_FAIL_ACT_T": com_fail_act_t, "COM_OBL_RC_ACT": 4,
                       "MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 0.5}}))
        mfile = tmp_path / "mission.yaml"
        mfile.write_text(yaml.safe_dump(mission))
        cport = free_port()
        relay = Relay(cport, cut_for=cut_for)
        gcs = GroundStation()
        made.update(relay=relay, gcs=gcs)
        relay.start()
        gcs.start()
        vehicle = _proc(["vehicle", "--profile", "realistic", "--lockstep", "--config", str(cfg), "--params",
                         str(params), "--offboard-url", f"udpout:127.0.0.1:{relay.port}",
                         "--gcs-url", f"udpout:127.0.0.1:{gcs.port}"],
                        stdout=subprocess.PIPE, stderr=open(tmp_path / "vehicle.err", "w"))
        made["vehicle"] = vehicle
        line = vehicle.stdout.readline()
        assert line.startswith("READY"), (tmp_path / "vehicle.err").read_text()
        companion = _proc(["companion", "--connect", f"udpin:127.0.0.1:{cport}", "--mission", str(mfile),
                           "--params", str(params), "--feedback-timeout", str(feedback_timeout)]
                          + (["--resume", "--resume-timeout", "10"] if cut_for is not None else []),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        made["companion"] = companion
        return vehicle, companion, relay, gcs

    yield start
    _end(made.get("companion"))
    _end(made.get("vehicle"))
    for k in ("relay", "gcs"):
        if k in made:
            made[k].close()


HOVER = {"name": "hover", "profile": "realistic", "limits": {"thrust": [0.0, 0.8], "tilt_max": 0.2},
         "segments": [{"type": "takeoff", "altitude": 1.5, "speed": 1.5, "settle": 0.5},
                      {"type": "hold", "duration": 600.0}]}


def test_feedback_loss_companion_stops_and_the_vehicle_lands(rig):
    vehicle, companion, relay, gcs = rig(HOVER, com_fail_act_t=0.3, cut_for=None, feedback_timeout=1.0)
    out, err = companion.communicate(timeout=60)
    assert companion.returncode == 3, err
    assert relay.cut_at is not None, err
    assert "feedback lost" in err and "stopped sending setpoints" in err
    assert relay.setpoints_after_cut <= 1          # at most one answer already on its way
    # The vehicle's own failsafe: hold, then the COM_OBL_RC_ACT action (land), landed and disarmed.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (gcs.armed is False and gcs.landed_state == 1):
        time.sleep(0.1)
    assert gcs.armed is False and gcs.landed_state == 1, (gcs.modes, gcs.texts)
    assert "OFFBOARD" in gcs.modes and "AUTO_LAND" in gcs.modes
    assert gcs.modes.index("AUTO_LAND") > gcs.modes.index("OFFBOARD")
    assert any("offboard" in t.lower() for t in gcs.texts), gcs.texts
    assert vehicle.poll() is None


def test_feedback_gap_resume(rig):
    # The link is under test here, not the tracking: the paper's laws on this airframe settle the hover
    # within about 0.15 m after the gap (the realistic airframe's known limit), so the hold accepts 0.3 m.
    mission = dict(HOVER, segments=[{"type": "takeoff", "altitude": 1.5, "speed": 1.5, "settle": 0.5},
                                    {"type": "hold", "duration": 8.0, "accept": {"settle_error": 0.3}},
                                    {"type": "land", "speed": 1.0}])
    vehicle, companion, relay, gcs = rig(mission, com_fail_act_t=25.0, cut_for=1.5, feedback_timeout=0.5)
    out, err = companion.communicate(timeout=60)
    assert relay.cut_at is not None
    assert "feedback lost" in err and "feedback back" in err, err
    assert companion.returncode == 0, err
    assert "AUTO_LOITER" in gcs.modes and gcs.modes[-1] == "OFFBOARD", gcs.modes   # held, then flown again
