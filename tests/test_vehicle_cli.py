"""``adrc-sitl vehicle``: bad input gets one line and exit code 2; signals end the process cleanly."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.config import PROFILES, load_vehicle_config
from sim_bridge.harness import READY_RE, Client, VehicleProcess, free_udp_port


def _run(*args, timeout=30):
    """The real command line in a child process."""
    return subprocess.run([sys.executable, "-m", "companion.cli", "vehicle", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


class _Result:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def _main(capsys, *args):
    """The same entry point in this process (``companion.cli.main``): bad input never gets to open a link."""
    from companion.cli import main
    rc = main(["vehicle", *map(str, args)])
    out = capsys.readouterr()
    return _Result(rc, out.out, out.err)


def test_bad_value_in_a_child_process():
    r = _run("--profile", "fast")
    assert r.returncode == 2 and r.stderr.strip() == (
        "adrc-sitl vehicle: error: --profile 'fast': allowed one of paper, realistic, x500")


@pytest.mark.parametrize("args, words", [
    (["--profile", "fast"], "--profile 'fast'"),
    (["--instance", "300"], "--instance 300"),
    (["--offboard-url", "tcp:127.0.0.1:5760"], "--offboard-url"),
    (["--gcs-url", "udpout:127.0.0.1:99999"], "out of range"),
    (["--offboard-bind", "nowhere"], "--offboard-bind"),
    (["--seed", "-1"], "--seed -1"),
])
def test_bad_cli_values(capsys, args, words):
    r = _main(capsys, *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


@pytest.mark.parametrize("text, words", [
    ("profile: {ground: maybe}\n", "profile.ground"),
    ("conditions: {initial_position: [0, 0]}\n", "conditions.initial_position"),
    ("conditions: {noise: {position_power: -1.0}}\n", "conditions.noise.position_power"),
    ("initial_position: [0, 0, 0]\n", "initial_position: unknown key"),
    ("params: {MPC_THR_HOVER: 2.0}\n", "MPC_THR_HOVER"),
    ("params: {NOT_A_PARAM: 1}\n", "NOT_A_PARAM"),
    ("wings: 2\n", "wings"),
    ("conditions: {physics_dt: 0.003}\n", "conditions.physics_dt"),
    ("seed: [1\n", "invalid YAML"),
])
def test_bad_vehicle_yaml(capsys, tmp_path, text, words):
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text(text)
    r = _main(capsys, "--config", cfg)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr


def test_bad_params_file_and_missing_file(capsys, tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text("attitude: {gpc: {N: 10, Nu: 20}}\n")
    r = _main(capsys, "--params", p)
    assert r.returncode == 2 and "Nu" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _main(capsys, "--config", tmp_path / "missing.yaml")
    assert r.returncode == 2 and "file not found" in r.stderr


def test_port_in_use_is_named(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        r = _main(capsys, "--offboard-url", f"udpout:127.0.0.1:{free_udp_port()}", "--offboard-bind", f"127.0.0.1:{port}",
                 "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}")
    finally:
        s.close()
    assert r.returncode == 2
    assert f"127.0.0.1:{port}" in r.stderr and "in use" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_ready_line_then_clean_exit_on_signal(tmp_path, sig):
    tlog = tmp_path / "v.tlog"
    po, pg, bo = free_udp_port(), free_udp_port(), free_udp_port()
    c = Client(po)
    vp = VehicleProcess(["--realtime", "--instance", "2", "--offboard-url", f"udpout:127.0.0.1:{po}",
                         "--offboard-bind", f"127.0.0.1:{bo}", "--gcs-url", f"udpout:127.0.0.1:{pg}",
                         "--tlog", tlog])
    try:
        assert READY_RE.match(vp.line.strip())
        assert vp.ready["sysid"] == 3 and vp.ready["offboard"] == ("127.0.0.1", bo)
        hb = c.wait("HEARTBEAT", 3)
        assert hb is not None and hb.get_srcSystem() == 3
        os.kill(vp.pid, sig)
        assert vp.proc.wait(10) == 0
    finally:
        vp.stop()
        c.close()
    assert tlog.stat().st_size > 0


def test_profiles_load_and_differ():
    paper, real = load_vehicle_config("paper"), load_vehicle_config("realistic")
    assert set(PROFILES) == {"paper", "realistic", "x500"}
    assert paper.profile.reverse_thrust and paper.profile.freeze_disarmed and not paper.profile.ground
    assert paper.profile.voltage_limits is None and paper.params["MPC_THR_HOVER"] == 0.05
    assert paper.conditions.initial_position == (1.0, 1.0, 1.0)
    assert real.profile.ground and real.profile.voltage_limits == (0.0, 9.8) and real.params["MPC_THR_HOVER"] == 0.5
    # Full thrust (normalized 1) is exactly the top of the voltage range: U1_max = g / hover = 4 ka V_max / m.
    v = real.conditions.vehicle
    assert abs(v.g / real.params["MPC_THR_HOVER"] - 4 * v.ka * real.profile.voltage_limits[1] / v.m) < 1e-9


def test_udpin_link_answers_whoever_talks():
    from mavlink_defs.connection import connect
    p = free_udp_port()
    vp = VehicleProcess(["--realtime", "--offboard-url", f"udpin:127.0.0.1:{p}",
                         "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}"])
    c = connect(f"udpout:127.0.0.1:{p}")
    try:
        assert vp.ready["offboard"] == ("127.0.0.1", p)
        c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert c.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
    finally:
        c.close()
        vp.stop()
