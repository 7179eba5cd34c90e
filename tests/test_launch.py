"""``adrc-sitl launch``: real vehicle and companion processes over real UDP, run folders, failures.

Every test picks its own free ports (the GCS link goes to a port of its own, the offboard link is
chosen by launch) and ends every process it started, by PID.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
from dataclasses import replace
import time

import pytest
import yaml

from companion import cli
from companion.control.params import ControllerParams
from companion.control.schema import to_mapping
from companion.metrics import LABELS
from companion.offboard import ROW_NAMES, read_flight_csv
from sim_bridge.experiment import load_experiment, run_experiment
from sim_bridge.harness import default_sigint
from sim_bridge.paper import PAPER_IAE
from mavlink_defs.connection import connect, free_udp_port as free_port
from companion.keygen import write_key
from mavlink_defs.signing import enable_signing
from mavlink_defs.px4 import MainMode, decode_custom_mode, mode_from_name

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAVLOGDUMP = pathlib.Path(sys.executable).parent / "mavlogdump.py"


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie of an exited child counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class Launch:
    """``adrc-sitl launch`` as a child process; its children's PIDs are read from its stderr."""

    def __init__(self, tmp_path, *args, gcs_port=None, plots=False, env=None):
        self.out = tmp_path / "runs"
        self.gcs_port = gcs_port or free_port()
        argv = [sys.executable, "-m", "companion.cli", "launch", "--json", "--out", str(self.out),
                "--gcs-url", f"udpout:127.0.0.1:{self.gcs_port}", *([] if plots else ["--no-plots"]), *args]
        # preexec_fn: Ctrl-C reaches it however the suite was started.
        self.p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=None if env is None else dict(os.environ, **env), preexec_fn=default_sigint)
        self.err: list[str] = []
        self.pids: dict[str, int] = {}
        self.flying = threading.Event()
        self._out: list[str] = []
        self._t = threading.Thread(target=self._read_err, daemon=True)
        self._t.start()
        self._to = threading.Thread(target=lambda: self._out.append(self.p.stdout.read()), daemon=True)
        self._to.start()

    def _read_err(self):
        for line in self.p.stderr:
            self.err.append(line)
            m = re.match(r"launch: (vehicle|companion) pid (\d+)", line)
            if m:
                self.pids[m.group(1)] = int(m.group(2))
            if "mission starts" in line:
                self.flying.set()

    def wait(self, timeout=60.0):
        try:
            self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self._t.join(5)
        self._to.join(5)
        self.stdout = "".join(self._out)
        return self.p.returncode

    def summary(self):
        return json.loads(self.stdout)

    def kill(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        for pid in self.pids.values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)

    def stderr(self):
        return "".join(self.err)


@pytest.fixture
def launch(tmp_path):
    runs = []

    def start(*args, **kw):
        r = Launch(tmp_path, *args, **kw)
        runs.append(r)
        return r
    yield start
    for r in runs:
        r.kill()


def mavlogdump_types(path) -> dict:
    out = subprocess.run([sys.executable, str(MAVLOGDUMP), "--types", "ODOMETRY,SET_ATTITUDE_TARGET,HEARTBEAT",
                          str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    counts: dict = {}
    for line in out.stdout.splitlines():
        m = re.search(r": ([A-Z_0-9]+) \{", line)
        if m:
            counts[m.group(1)] = counts.get(m.group(1), 0) + 1
    return counts


def long_mission(tmp_path, profile="paper", seconds=300.0) -> pathlib.Path:
    p = tmp_path / "long.yaml"
    segs = [{"type": "hold", "duration": seconds, "position": [1.0, 1.0, 1.0]}]
    if profile == "realistic":
        segs = [{"type": "takeoff", "altitude": 1.5, "speed": 1.5, "settle": 0.5}, {"type": "hold", "duration": seconds}]
    p.write_text(yaml.safe_dump({"name": "long", "profile": profile, "limits": None if profile == "paper" else
                                 {"thrust": [0.0, 0.8], "tilt_max": 0.2},
                                 "segments": segs}))
    return p


# --------------------------------------------------------------------------- the paper's experiments

@pytest.mark.parametrize("controller, spawn", [("adrc", "fork"), ("pid", "exec")])
def test_setpoint_lockstep_equals_in_process_other_laws(launch, controller, spawn):
    """Either way of starting the children (forked from launch, the default; or each a fresh interpreter)."""
    r = launch("--mission", "setpoint", "--controller", controller, env={"ADRC_SITL_SPAWN": spawn})
    assert r.wait() == 0, r.stderr()
    s = r.summary()
    assert s["processes"]["vehicle"]["started"] == s["processes"]["companion"]["started"] == spawn
    ref = run_experiment(load_experiment("setpoint"), controller).iae
    for a in ("x", "y", "z", "psi"):
        assert abs(s["iae"][a] - ref[a]) <= 1e-3 * ref[a], (a, s["iae"][a], ref[a])
    assert s["controller"] == controller and s["paper_iae"] == PAPER_IAE[2][LABELS[controller]]


def test_setpoint_lockstep_equals_in_process_and_run_folder(launch):
    r = launch("--mission", "setpoint", plots=True)
    assert r.wait() == 0, r.stderr()
    s = r.summary()
    assert s["mission"] == "setpoint" and s["completed"] is True and s["exit_code"] == 0
    assert set(s["iae"]) == {"x", "y", "z", "psi"}
    # Equivalence: the noise-free set-point run over MAVLink gives the in-process IAE.
    ref = run_experiment(load_experiment("setpoint"), "adrc-gpc").iae
    for a in ("x", "y", "z", "psi"):
        assert abs(s["iae"][a] - ref[a]) <= 1e-3 * ref[a], (a, s["iae"][a], ref[a])
    assert s["paper_iae"] == PAPER_IAE[2]["ADRC-GPC"]
    assert s["time_in_offboard"] == pytest.approx(10.0)
    d = pathlib.Path(s["run_dir"])
    assert d.parent == r.out and d.name.endswith("-setpoint")
    assert json.loads((d / "summary.json").read_text()) == s
    # Both sides' logs, readable by pymavlink's mavlogdump.py, each with the full exchange.
    for side in ("vehicle", "companion"):
        counts = mavlogdump_types(d / f"{side}.tlog")
        assert counts.get("ODOMETRY", 0) >= 2000 and counts.get("SET_ATTITUDE_TARGET", 0) >= 2000, (side, counts)
        assert counts.get("HEARTBEAT", 0) >= 2
    rows = read_flight_csv(d / "flight.csv")
    assert len(rows) == 2000 and (d / "flight.csv").read_text().splitlines()[0] == ",".join(ROW_NAMES)
    assert rows[0][3:7] == (0.0, 0.0, 0.0, 1.0) and rows[0][7:10] == (1.0, 1.0, 1.0)
    for png in ("position.png", "commands.png", "track.png"):
        assert (d / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The vehicle conditions came from the experiment through the run plan, which both processes read.
    plan = yaml.safe_load((d / "plan.yaml").read_text())
    cond = plan["vehicle"]["conditions"]
    assert cond["initial_position"] == [1.0, 1.0, 1.0] and cond["disturbance"]["kind"] == "none"
    assert plan["launch"]["controller"] == "adrc-gpc" and plan["experiment"]["name"] == "setpoint"
    assert (d / "mission.yaml").read_text() == (ROOT / "companion" / "missions" / "setpoint.yaml").read_text()
    for side in ("vehicle", "companion"):
        assert str(d / "plan.yaml") in s["processes"][side]["argv"]


def test_the_papers_laws_limit_cycle_on_the_realistic_square(launch, tmp_path):
    """The paper's laws (attitude lambda 1e-4) limit-cycle against the realistic airframe's limits and the run
    says so (exit 1, the criterion named), though it lands and disarms.  On the profile's EKF2-like estimate the
    cycle may already miss the take-off's reach (seen in one of two runs): the run names the first criterion missed.  (The airframe's own design flies the
    square to every criterion: tests/test_missiontest.py, which flies each shipped mission once.)"""
    paper = tmp_path / "paper.yaml"
    paper.write_text(yaml.safe_dump(to_mapping(replace(ControllerParams(), attitude=replace(
        ControllerParams().attitude, gpc=replace(ControllerParams().attitude.gpc, lam=1e-4))))))
    r = launch("--mission", "square", "--params", str(paper))
    assert r.wait() == 1, r.stderr()
    s = r.summary()
    assert not s["completed"] and s["exit_code"] == 1 and s["controller"] == "adrc-gpc"
    assert re.match(r"mission failed: segment (1/4 takeoff: reach|2/4 waypoints: settle_error) ", s["outcome"])
    failed = {name for seg in s["segments"] for name, c in seg["criteria"].items() if not c["passed"]}
    assert {"settle_error", "tilt_pp"} <= failed and "clearance" not in failed
    assert "landed at" in r.stderr() and s["companion"]["saturated_steps"] > 0


# --------------------------------------------------------------------------- a ground station takes over

def test_ground_station_sees_offboard_then_takes_over(launch, tmp_path):
    """A ground station without the run's signing key is refused (counted and reported); with it, its
    mode change takes the vehicle over and the companion reports the take-over."""
    key_file = tmp_path / "gcs.key"
    key = write_key(key_file)
    gcs_port = free_port()
    gcs = connect(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    try:
        r = launch("--mission", str(long_mission(tmp_path)), "--signing-key", str(key_file), gcs_port=gcs_port)
        seen = {"offboard_armed": False, "position": False}
        deadline = time.monotonic() + 30
        unsigned_sent = signed_sent = refused = False
        main, sub = mode_from_name("AUTO_LOITER")
        while time.monotonic() < deadline and r.p.poll() is None:
            m = gcs.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                mode, _ = decode_custom_mode(m.custom_mode)
                if mode == MainMode.OFFBOARD and m.base_mode & 128:
                    seen["offboard_armed"] = True
            elif t in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
                seen["position"] = True
            elif t == "STATUSTEXT" and "COMMAND_LONG (unsigned)" in m.text:
                refused = True
            if all(seen.values()) and not unsigned_sent:
                gcs.mav.command_long_send(m.get_srcSystem(), 1, 176, 0, 1, main, sub, 0, 0, 0, 0)
                unsigned_sent = True
            if t == "COMMAND_ACK" and m.command == 176:
                assert signed_sent, "an unsigned DO_SET_MODE was answered"
                assert m.result == 0
                break
            if refused and not signed_sent:
                enable_signing(gcs.mav, key, link_id=7)
                gcs.mav.command_long_send(m.get_srcSystem(), 1, 176, 0, 1, main, sub, 0, 0, 0, 0)
                signed_sent = True
        assert seen == {"offboard_armed": True, "position": True} and refused and signed_sent
        code = r.wait(30)
    finally:
        gcs.close()
    assert code == 4, r.stderr()
    s = r.summary()
    assert not s["completed"] and "left OFFBOARD" in s["outcome"] and "AUTO_LOITER" in s["outcome"]
    assert s["processes"]["vehicle"]["exit"] == 0 and s["processes"]["companion"]["exit"] == 4


# --------------------------------------------------------------------------- processes ending

@pytest.mark.parametrize("victim, code", [("vehicle", 6), ("companion", 7)])
def test_killing_either_process_ends_the_other(launch, tmp_path, victim, code):
    r = launch("--mission", str(long_mission(tmp_path)))
    assert r.flying.wait(30), r.stderr()
    time.sleep(1.0)
    os.kill(r.pids[victim], signal.SIGKILL)
    assert r.wait(30) == code, r.stderr()
    for pid in r.pids.values():
        assert not alive(pid)
    s = r.summary()
    assert not s["completed"] and s["exit_code"] == code
    d = pathlib.Path(s["run_dir"])
    assert json.loads((d / "summary.json").read_text())["exit_code"] == code
    rows = read_flight_csv(d / "flight.csv")
    assert len(rows) > 50 and s["samples"] >= len(rows) - 400
    for side in ("vehicle", "companion"):
        assert mavlogdump_types(d / f"{side}.tlog").get("ODOMETRY", 0) > 50


def test_sigkill_of_launch_ends_its_children_within_a_second(launch, tmp_path):
    """launch killed outright cannot stop its children: the kernel signals them (PR_SET_PDEATHSIG)."""
    r = launch("--mission", str(long_mission(tmp_path)))
    assert r.flying.wait(30), r.stderr()
    children = dict(r.pids)
    assert set(children) == {"vehicle", "companion"}
    os.kill(r.p.pid, signal.SIGKILL)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and any(alive(pid) for pid in children.values()):
        time.sleep(0.02)
    assert not any(alive(pid) for pid in children.values()), children


def test_ctrl_c_ends_both_and_leaves_the_folder(launch, tmp_path):
    r = launch("--mission", str(long_mission(tmp_path)))
    assert r.flying.wait(30), r.stderr()
    time.sleep(0.3)
    r.p.send_signal(signal.SIGINT)
    assert r.wait(30) == 130
    for pid in r.pids.values():
        assert not alive(pid)
    s = r.summary()
    assert s["outcome"] == "interrupted" and not s["completed"]
    d = pathlib.Path(s["run_dir"])
    assert read_flight_csv(d / "flight.csv") and (d / "vehicle.tlog").stat().st_size > 0


def test_realtime_launch(launch, tmp_path):
    p = tmp_path / "short.yaml"
    p.write_text(yaml.safe_dump({"name": "short", "profile": "paper", "limits": None,
                                 "segments": [{"type": "step", "position": [1.0, 1.0, 1.5], "duration": 2.0}]}))
    t0 = time.monotonic()
    r = launch("--mission", str(p), "--realtime")
    assert r.wait(60) == 0, r.stderr()
    s = r.summary()
    assert s["completed"] and not s["lockstep"]
    assert s["timing"]["flight_wall_s"] >= 1.9            # paced by the wall clock
    assert time.monotonic() - t0 >= 2.0
    # It answers (nearly) every state of the 400: a loaded 2-core host (the suite's other worker beside it) has
    # been seen to miss 20 of them in a burst.
    assert s["iae"]["z"] < 0.5 and s["companion"]["latency_us"]["n"] >= 360


# --------------------------------------------------------------------------- bad input

def test_launch_bad_input_one_line_no_folder(tmp_path, capsys, monkeypatch):
    out = tmp_path / "runs"
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments: [{type: hold, duration: -2}]\n")
    indoor = tmp_path / "indoor.yaml"
    indoor.write_text("profile: indoor\nsegments: [{type: hold, duration: 1}]\n")
    params = tmp_path / "params.yaml"
    params.write_text("attitude: {gpc: {lamda: 1.0e-4}}\n")
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x00\x01\x02\xff")
    cases = [(["--mission", "no-such-mission"], "no such mission"),
             (["--mission", str(indoor)], "profile: value 'indoor' not allowed"),
             (["--mission", "setpoint", "--params", str(params)], "attitude.gpc.lamda: unknown key"),
             (["--mission", str(binary)], "binary content"),
             (["--mission", "setpoint", "--instance", "255"], "--instance"),
             (["--mission", str(bad)], "segments[0].duration"),
             (["--mission", "setpoint", "--gcs-url", "udp:1.2.3.4"], "--gcs-url"),
             (["--mission", "setpoint", "--vehicle-param", "COM_OF_LOSS_T=-5"], "COM_OF_LOSS_T"),
             (["--mission", "setpoint", "--vehicle-param", "NO_SUCH_PARAM=1"], "unknown parameter"),
             (["--mission", "setpoint", "--vehicle-param", "ATT_GPC_LAM=1e-4"], "attitude-loop parameter")]
    for args, words in cases:
        code = cli.main(["launch", "--out", str(out), *args])
        err = capsys.readouterr().err
        assert code == 2, (args, err)
        lines = [l for l in err.splitlines() if l.strip()]
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in err, (args, err)
    monkeypatch.setenv("ADRC_SITL_SPAWN", "spoon")
    code = cli.main(["launch", "--out", str(out), "--mission", "setpoint"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "adrc-sitl launch: error: ADRC_SITL_SPAWN='spoon': allowed fork, exec", err
    monkeypatch.delenv("ADRC_SITL_SPAWN")
    assert not out.exists()
    code = cli.main(["launch", "--mission", "setpoint", "--out", "/proc/no-runs-here"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--out /proc/no-runs-here: cannot create" in err
