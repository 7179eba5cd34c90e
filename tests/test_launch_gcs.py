"""``adrc-sitl launch`` beside a ground station: a take-over, the vehicle kept for it, several vehicles on one GCS.

Real launch, vehicle and companion processes on 127.0.0.1; the ground station is a pymavlink socket (or a raw UDP
socket) of the test's own, on a free port: no test sends to, or listens on, 14550.  Every process is ended by PID.
"""
from __future__ import annotations

import argparse
import json
import os
import pty
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from companion.keygen import write_key
from mavlink_defs import dialect
from mavlink_defs.connection import connect, free_udp_port
from mavlink_defs.px4 import MainMode, custom_mode, decode_custom_mode, mode_from_name
from mavlink_defs.signing import enable_signing
from sim_bridge.harness import child_pids, default_sigint, udp_ports
from sim_bridge.launch import add_arguments, plan_from_args
from sim_bridge.launch.plan import after_takeover_policy
from sim_bridge.launch.processes import gcs_text, gcs_vehicle_args, start_failure_text, takeover_mode

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LOITER = mode_from_name("AUTO_LOITER")
TAKEN_OVER = 4          # companion.offboard EXIT_TAKEN_OVER, which launch passes on


def alive(pid: int) -> bool:
    """``pid`` runs (a zombie counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def gone_within(pids, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while any(alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def hold_mission(tmp_path, seconds: float = 300.0):
    """A long hold (the paper's airframe, lockstep: about 12x real time); a take-over or a signal ends it."""
    p = tmp_path / "hold.yaml"
    p.write_text(yaml.safe_dump({"name": "hold", "profile": "paper", "limits": None,
                                 "segments": [{"type": "hold", "duration": seconds, "position": [1.0, 1.0, 1.0]}]}))
    return p


class Launch:
    """``adrc-sitl launch --json`` as a child; its stderr lines are kept and its children's PIDs read from them."""

    def __init__(self, tmp_path, *args, gcs_url: str, terminal: bool = False):
        argv = [sys.executable, "-m", "companion.cli", "launch", "--json", "--no-plots",
                "--out", str(tmp_path / "runs"), "--gcs-url", gcs_url, *map(str, args)]
        if terminal:       # as at a terminal: stdin and stderr a pseudo-terminal
            master, tty = pty.openpty()
            self.p = subprocess.Popen(argv, stdin=tty, stdout=subprocess.PIPE, stderr=tty, text=True,
                                      preexec_fn=default_sigint)
            os.close(tty)
            self.err = open(master, errors="replace")
        else:
            self.p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, preexec_fn=default_sigint,
                                      stderr=subprocess.PIPE, text=True)
            self.err = self.p.stderr
        self.lines: list[str] = []
        self.pids: dict[str, int] = {}
        self.seen = threading.Condition()
        self._out: list[str] = []
        self._threads = [threading.Thread(target=self._read_err, daemon=True),
                         threading.Thread(target=lambda: self._out.append(self.p.stdout.read()), daemon=True)]
        for t in self._threads:
            t.start()

    def _read_err(self):
        try:
            for line in self.err:
                m = re.search(r"launch: (vehicle|companion) pid (\d+)", line)
                with self.seen:
                    if m:
                        self.pids[m.group(1)] = int(m.group(2))
                    self.lines.append(line)
                    self.seen.notify_all()
        except OSError:        # a pseudo-terminal's reader gets EIO once the child has closed it
            pass
        finally:
            self.err.close()

    def line(self, pattern: str, timeout: float = 20.0) -> str | None:
        """The first stderr line matching ``pattern``, waiting for it."""
        with self.seen:
            ok = self.seen.wait_for(lambda: any(re.search(pattern, ln) for ln in self.lines), timeout)
            return next(ln for ln in self.lines if re.search(pattern, ln)) if ok else None

    def wait(self, timeout: float) -> int:
        self.p.wait(timeout)
        for t in self._threads:
            t.join(5)
        return self.p.returncode

    def summary(self) -> dict:
        return json.loads("".join(self._out))

    def stderr(self) -> str:
        return "".join(self.lines)

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()
        for pid in self.pids.values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def launch(tmp_path):
    runs = []

    def start(*args, **kw):
        runs.append(Launch(tmp_path, *args, **kw))
        return runs[-1]
    yield start
    for r in runs:
        r.kill()


@pytest.fixture
def key(tmp_path):
    """The run's signing key, which the ground station signs with: (key file, key)."""
    path = tmp_path / "gcs.key"
    return path, write_key(path)


def station(url: str, key: bytes):
    """A ground station (system 255, component MISSIONPLANNER) signing with ``key``."""
    conn = connect(url, source_system=255, source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER)
    enable_signing(conn.mav, key, link_id=7)
    return conn


@pytest.fixture
def gcs(key):
    """A signing ground station listening on a free port (the launch's --gcs-url sends there): (conn, key file)."""
    port = free_udp_port()
    conn = station(f"udpin:127.0.0.1:{port}", key[1])
    conn.url = f"udpout:127.0.0.1:{port}"
    yield conn, key[0]
    conn.close()


def vehicle_heartbeat(m) -> tuple[int, bool] | None:
    """(main mode, armed) of an autopilot's HEARTBEAT, else None."""
    if m.get_type() != "HEARTBEAT" or m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
        return None
    return decode_custom_mode(m.custom_mode)[0], bool(m.base_mode & ARMED)


def take_over(conn, via: str, timeout: float = 20.0):
    """Wait until the vehicle flies OFFBOARD armed, then switch it to AUTO_LOITER as a ground station does;
    returns the accepted answer (a COMMAND_ACK, or the HEARTBEAT showing the new mode after SET_MODE)."""
    deadline = time.monotonic() + timeout
    sent = False
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.5)
        if m is None:
            continue
        hb = vehicle_heartbeat(m)
        if hb == (MainMode.OFFBOARD, True) and not sent:
            target = m.get_srcSystem()
            if via == "command":
                conn.mav.command_long_send(target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, CUSTOM, *LOITER, 0, 0, 0, 0)
            else:
                conn.mav.set_mode_send(target, CUSTOM, custom_mode(*LOITER))
            sent = True
        elif sent and _answers(m, hb, via):
            return m
    return None


def _answers(m, hb, via: str) -> bool:
    """``m`` answers the take-over sent ``via`` (DO_SET_MODE's ACK; SET_MODE has none: the new mode)."""
    if via == "command":
        return m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE
    return hb is not None and hb[0] == MainMode.AUTO


# --------------------------------------------------------------------------- the decisions

def test_the_default_after_a_takeover_waits_only_for_a_person_at_a_terminal():
    assert after_takeover_policy(None, interactive=True) == "wait"
    assert after_takeover_policy(None, interactive=False) == "stop"
    assert after_takeover_policy("stop", interactive=True) == "stop"
    assert after_takeover_policy("wait", interactive=False) == "wait"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = plan_from_args(parser.parse_args(["--mission", "setpoint", "--gcs-url", "NONE", "--instance", "4"]))
    assert plan.after_takeover == "stop" and plan.gcs_url == "none" and not plan.timeout_given   # not a terminal
    launch_block = plan.blocks()["launch"]
    assert launch_block["gcs_url"] == "none" and launch_block["after_takeover"] == "stop"


def test_the_ground_station_link_follows_px4_sitl_instances():
    """To this host's 14550 the link leaves from 18570+N as PX4 SITL's (one vehicle per instance); elsewhere
    from a free port; ``none`` listens on a free loopback port."""
    shared = "udpout:127.0.0.1:14550"
    assert gcs_vehicle_args(shared, 0) == ["--gcs-url", shared, "--gcs-bind", "127.0.0.1:18570"]
    assert gcs_vehicle_args(shared, 3) == ["--gcs-url", shared, "--gcs-bind", "127.0.0.1:18573"]
    assert gcs_vehicle_args("udpout:10.0.0.5:14550", 3) == ["--gcs-url", "udpout:10.0.0.5:14550"]
    assert gcs_vehicle_args("udpout:127.0.0.1:9999", 3) == ["--gcs-url", "udpout:127.0.0.1:9999"]
    assert gcs_vehicle_args("none", 3) == ["--gcs-url", "udpin:127.0.0.1:0"]
    assert gcs_text(shared, 3) == "system id 4, ground-station link to 127.0.0.1:14550 from port 18573"
    assert gcs_text("none", 0).startswith("system id 1, no ground-station link")
    assert takeover_mode(4, {"exit_code": 4, "modes": ["OFFBOARD armed", "AUTO_LOITER armed"]}) == "AUTO_LOITER"
    assert takeover_mode(4, {"exit_code": 4, "modes": ["OFFBOARD armed", "OFFBOARD"]}) == "OFFBOARD, disarmed"
    assert takeover_mode(0, {"exit_code": 0, "modes": ["OFFBOARD armed"]}) is None
    assert takeover_mode(7, None) is None


def test_a_taken_instance_port_is_named_as_such(tmp_path):
    """The vehicle's own refusal to bind a taken 18570+N (a real vehicle process, its GCS link to a test port)
    becomes launch's reason: the instance is in use."""
    instance = 200
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        held.bind(("0.0.0.0", 18570 + instance))         # as a PX4 SITL vehicle of that instance binds it
    except OSError:
        held.close()
        pytest.skip(f"port {18570 + instance} is in use here")
    try:
        p = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--profile", "paper", "--instance", str(instance),
                            "--offboard-url", f"udpout:127.0.0.1:{free_udp_port()}",
                            "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}",
                            "--gcs-bind", f"127.0.0.1:{18570 + instance}"],
                           capture_output=True, text=True, timeout=60, check=False)
    finally:
        held.close()
    assert p.returncode == 2 and not p.stdout, (p.stdout, p.stderr)
    line = p.stderr.strip().splitlines()[-1]
    why = start_failure_text(line, "udpout:127.0.0.1:14550", instance)
    assert why.startswith(f"instance {instance} is in use: local port {18570 + instance} is taken"), why
    assert "system id 201" in why and "--instance" in why
    assert start_failure_text(line, f"udpout:127.0.0.1:{free_udp_port()}", instance) == line


# --------------------------------------------------------------------------- a ground station takes over

def test_after_takeover_wait_keeps_the_vehicle_until_ctrl_c(launch, gcs, tmp_path):
    """DO_SET_MODE AUTO_LOITER from the GCS: the companion stops (exit 4), the vehicle stays, armed in
    AUTO_LOITER in the air and on the GCS link, until SIGINT; then launch ends it and reports the take-over."""
    conn, key_file = gcs
    r = launch("--mission", hold_mission(tmp_path), "--signing-key", key_file, "--after-takeover", "wait",
               "--timeout", "60", gcs_url=conn.url)
    start = r.line(r"launch: vehicle pid")
    assert start and "system id 1, ground-station link to 127.0.0.1:" in start, r.stderr()
    ack = take_over(conn, "command")
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, r.stderr()
    line = r.line(r"launch: the vehicle was taken over", timeout=10)
    assert line and "(mode AUTO_LOITER)" in line and "until you press Ctrl-C" in line, r.stderr()
    t_over = time.monotonic()
    vehicle, companion = r.pids["vehicle"], r.pids["companion"]
    assert not alive(companion) and alive(vehicle)
    assert child_pids(r.p.pid) == [vehicle]                  # only the vehicle stays
    # The vehicle keeps flying for the GCS: heartbeats armed in AUTO_LOITER, in the air (1 m up).
    beats, heights = [], []
    while time.monotonic() - t_over < 2.5:
        m = conn.recv_match(blocking=True, timeout=0.5)
        if m is None:
            continue
        hb = vehicle_heartbeat(m)
        if hb is not None:
            beats.append((hb, decode_custom_mode(m.custom_mode)))
        elif m.get_type() == "LOCAL_POSITION_NED":
            heights.append(-m.z)
    assert len(beats) >= 2 and all(b == ((MainMode.AUTO, True), LOITER) for b in beats), beats
    assert heights and min(heights) > 0.5, heights[-5:]
    assert alive(vehicle) and r.p.poll() is None
    r.p.send_signal(signal.SIGINT)
    assert gone_within([vehicle], 1.0)
    assert r.wait(10) == TAKEN_OVER, r.stderr()
    assert gone_within([vehicle, companion, r.p.pid], 1.0)
    assert re.search(r"launch: Ctrl-C: ending the vehicle \(pid \d+\) after [\d.]+ s", r.stderr())
    s = r.summary()
    assert not s["completed"] and s["exit_code"] == TAKEN_OVER
    assert "left OFFBOARD" in s["outcome"] and "AUTO_LOITER" in s["outcome"] and "until Ctrl-C" in s["outcome"]
    kept = s["after_takeover"]["kept"]
    assert s["after_takeover"]["policy"] == "wait" and kept["mode"] == "AUTO_LOITER" and kept["ended_by"] == "Ctrl-C"
    assert kept["seconds"] >= 2.5
    assert s["processes"]["vehicle"]["exit"] == 0 and s["processes"]["companion"]["exit"] == TAKEN_OVER
    assert s["system_id"] == 1 and s["gcs_url"] == conn.url


def test_after_takeover_stop_ends_everything_at_once(launch, gcs, tmp_path):
    """SET_MODE AUTO_LOITER (as MAVProxy sends it) with ``--after-takeover stop``: launch ends the vehicle with
    the companion, as before, and says so in the summary."""
    conn, key_file = gcs
    r = launch("--mission", hold_mission(tmp_path), "--signing-key", key_file, "--after-takeover", "stop",
               "--instance", "6", gcs_url=conn.url)
    assert take_over(conn, "set_mode") is not None, r.stderr()
    t_over = time.monotonic()
    assert r.wait(10) == TAKEN_OVER, r.stderr()
    assert time.monotonic() - t_over < 5.0
    assert gone_within(r.pids.values(), 1.0)
    assert "was taken over" not in r.stderr()
    s = r.summary()
    assert not s["completed"] and "AUTO_LOITER" in s["outcome"] and s["system_id"] == 7
    assert s["after_takeover"] == {"policy": "stop", "kept": None}
    assert s["processes"]["vehicle"]["exit"] == 0 and s["processes"]["companion"]["exit"] == TAKEN_OVER


# --------------------------------------------------------------------------- several vehicles, one GCS

def _datagrams(sock, until: float, parsers: dict, out: list) -> None:
    """Read datagrams into (source address, message) until ``until`` (monotonic); one parser per sender."""
    mod = dialect.load()
    while time.monotonic() < until:
        sock.settimeout(max(0.01, until - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        mav = parsers.setdefault(addr, mod.MAVLink(None))
        mav.robust_parsing = True
        out.extend((addr, m) for m in (mav.parse_buffer(data) or []))


def test_several_launches_beside_one_ground_station(launch, tmp_path):
    """Instances 1 and 2 send to one GCS port: system ids 2 and 3, each from a port of its own, each named in
    its start line.  The launch at a (pseudo-)terminal plans to wait after a take-over; the piped one does not."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    mission = hold_mission(tmp_path)
    try:
        runs = [launch("--mission", mission, "--instance", "1", gcs_url=f"udpout:127.0.0.1:{port}", terminal=True),
                launch("--mission", mission, "--instance", "2", gcs_url=f"udpout:127.0.0.1:{port}")]
        heard: list = []
        try:
            for r in runs:
                assert r.line("mission starts"), r.stderr()
            _datagrams(sock, time.monotonic() + 1.0, {}, heard)
            vehicles = [r.pids["vehicle"] for r in runs]
            local = [set(udp_ports(pid)) for pid in vehicles]
        finally:
            for r in runs:
                r.p.send_signal(signal.SIGINT)
        codes = [r.wait(20) for r in runs]
    finally:
        sock.close()
    assert codes == [130, 130], [r.stderr()[-2000:] for r in runs]
    beats = {(addr, m.get_srcSystem()) for addr, m in heard
             if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1}
    assert {sysid for _, sysid in beats} == {2, 3} and len(beats) == 2, beats   # one source port each
    assert not local[0] & local[1]
    for (addr, sysid) in beats:
        assert addr[1] in local[sysid - 2]
    starts = [r.line(r"launch: vehicle pid") for r in runs]
    for i, start in enumerate(starts):
        assert f"system id {i + 2}, ground-station link to 127.0.0.1:{port}" in start, start
    summaries = [r.summary() for r in runs]
    assert [s["system_id"] for s in summaries] == [2, 3]
    assert [s["after_takeover"]["policy"] for s in summaries] == ["wait", "stop"]
    for r in runs:
        assert gone_within(r.pids.values(), 1.0)


def test_a_ground_station_connects_to_a_vehicle_without_a_link(launch, key, tmp_path):
    """``--gcs-url none``: the vehicle listens on a loopback port (its READY line) and sends nothing until a
    ground station writes to it; then it streams to that station, which can take it over."""
    key_file, secret = key
    r = launch("--mission", hold_mission(tmp_path), "--signing-key", key_file, "--instance", "5",
               "--after-takeover", "stop", gcs_url="none")
    ready = r.line(r"launch: READY ")
    assert ready, r.stderr()
    port = int(re.search(r"gcs=127\.0\.0\.1:(\d+)", ready).group(1))
    assert r.line("mission starts"), r.stderr()
    assert port in udp_ports(r.pids["vehicle"])
    conn = station(f"udpout:127.0.0.1:{port}", secret)
    try:
        conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        ack = take_over(conn, "command", timeout=10)
    finally:
        conn.close()
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.get_srcSystem() == 6, r.stderr()
    assert r.wait(10) == TAKEN_OVER, r.stderr()
    assert gone_within(r.pids.values(), 1.0)
    s = r.summary()
    assert s["gcs_url"] == "none" and s["system_id"] == 6
    argv = s["processes"]["vehicle"]["argv"]
    assert argv[argv.index("--gcs-url") + 1] == "udpin:127.0.0.1:0" and not any("14550" in a for a in argv)
