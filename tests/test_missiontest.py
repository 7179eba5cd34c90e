"""``adrc-sitl test``: every shipped mission as a test case, two at once, a JUnit report read by a real JUnit
consumer's parser (junitparser); bad input one line, exit 2, nothing flown; the ``sitl`` pytest fixture of the
package's plugin, through the example file that ships in examples/."""
from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys

import pytest
import yaml
from junitparser import Failure, JUnitXml

from companion import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "companion" / "missions"
EXAMPLES = ROOT / "examples"
# Shipped missions that no law flies (README, "The paper's experiments on the realistic airframe": eq. (50)'s
# disturbance is beyond the realistic airframe's authority).
BEYOND_AUTHORITY = {"realistic-circle", "realistic-disturbance"}
# (wind-hold, 0.10 m at the 95th percentile in moderate turbulence, is flown: README, "Wind, drag and the
# disturbance estimate".)
EXPECTED_FAILURES = BEYOND_AUTHORITY


def _impossible_hover(tmp_path) -> pathlib.Path:
    """The example hover mission with a hold criterion no flight meets (1 nm)."""
    m = yaml.safe_load((EXAMPLES / "hover.yaml").read_text())
    m["name"] = "impossible-hover"
    m["segments"][1]["accept"]["settle_error"] = 1e-9
    p = tmp_path / "impossible-hover.yaml"
    p.write_text(yaml.safe_dump(m))
    return p


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("missiontest")
    report = tmp / "report.xml"
    p = subprocess.run([sys.executable, "-m", "companion.cli", "test", str(MISSIONS), str(_impossible_hover(tmp)),
                        "--jobs", "2", "--junit", str(report), "--json", "--out", str(tmp / "runs")],
                       capture_output=True, text=True, timeout=600)
    return p, json.loads(p.stdout), JUnitXml.fromfile(str(report))


@pytest.mark.slow
def test_every_shipped_mission_is_a_case_with_its_verdict(shipped):
    p, doc, _ = shipped
    names = [c["name"] for c in doc["cases"]]
    shipped_names = sorted(yaml.safe_load(f.read_text())["name"] for f in MISSIONS.glob("*.yaml"))
    assert sorted(names[:-1]) == shipped_names and names[-1] == "impossible-hover"
    assert p.returncode == 1, p.stderr[-2000:]                       # a case failed
    for c in doc["cases"]:
        expected = c["name"] not in EXPECTED_FAILURES | {"impossible-hover"}
        assert c["passed"] == expected, c
        assert pathlib.Path(c["run_dir"], "summary.json").exists()
        if not c["passed"]:
            assert c["failed"] or c["exit_code"] != 0
    impossible = doc["cases"][-1]
    assert impossible["exit_code"] == 1 and impossible["failed"][0].startswith("segment 2/3 hold: settle_error ")
    assert doc["passed"] == len(names) - len(EXPECTED_FAILURES) - 1 and doc["jobs"] == 2
    assert pathlib.Path(doc["run_dir"], "results.json").exists()


@pytest.mark.slow
def test_x500_circle_track_as_the_runner_flew_it_previews_the_paths(shipped):
    """x500-circle-track's case (ADRC-GPC over PX4's loops, two processes in lockstep): the circle's and the eight's
    last full lap within 0.05 m of the path, and the circle's first 10 s (from rest on the path) IAE x and y
    each under 0.6 m s, from the run folder's summary.json and flight.csv (README, "Tracking a known reference";
    without the preview the circle lags 0.30 m)."""
    import numpy as np
    _, doc, _ = shipped
    case = next(c for c in doc["cases"] if c["name"] == "x500-circle-track")
    run = pathlib.Path(case["run_dir"])
    summary = json.loads((run / "summary.json").read_text())
    errors = {s["type"]: s["criteria"]["track_error"]["measured"] for s in summary["segments"]
              if "track_error" in s["criteria"]}
    assert errors["circle"] < 0.05 and errors["figure8"] < 0.05, errors
    circle = next(i for i, seg in enumerate(yaml.safe_load((MISSIONS / "x500-circle-track.yaml").read_text())
                                            ["segments"]) if seg["type"] == "circle")
    rows = np.genfromtxt(run / "flight.csv", delimiter=",", names=True)
    rows = rows[rows["segment"] == circle]
    rows = rows[rows["t"] < rows["t"][0] + 10.0]
    dt = float(np.median(np.diff(rows["t"])))
    iae = [float(np.abs(rows[f"ref_{a}"] - rows[a]).sum() * dt) for a in ("x", "y")]
    assert len(rows) > 1000 and max(iae) < 0.6, iae


@pytest.mark.slow
def test_the_junit_report_lists_each_case_and_why_it_failed(shipped):
    _, doc, xml = shipped
    cases = [c for suite in xml for c in suite]
    assert [c.name for c in cases] == [c["name"] for c in doc["cases"]]
    for case, c in zip(cases, doc["cases"]):
        failures = [r for r in case.result if isinstance(r, Failure)]
        assert bool(failures) == (not c["passed"]), case.name
        assert case.time == pytest.approx(c["wall_s"], abs=1e-3)
        if failures:
            assert failures[0].message == ("; ".join(c["failed"]) or c["outcome"])
            assert "companion.log" in failures[0].text and "vehicle.log" in failures[0].text
    assert "settle_error" in [r for r in cases[-1].result if isinstance(r, Failure)][0].message
    suite = next(iter(xml))
    assert suite.tests == len(cases) and suite.failures == len(cases) - doc["passed"]


# --------------------------------------------------------------------------- the shipped missions' flights
# Each shipped mission is flown once, by the runner (as launch flies it); what its flight must show is checked
# here on its run folder.

def _case(shipped, name: str) -> tuple[dict, str]:
    _, doc, _ = shipped
    c = next(c for c in doc["cases"] if c["name"] == name)
    d = pathlib.Path(c["run_dir"])
    return json.loads((d / "summary.json").read_text()), (d / "companion.log").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("name, bounds", [
    ("disturbance", {"x": 0.55, "y": 0.55, "z": 0.55, "psi": 0.10}),
    ("circle", {"x": 3.0, "y": 3.0, "z": 0.6, "psi": 0.10}),
])
def test_paper_experiments_over_mavlink(shipped, name, bounds):
    from sim_bridge.experiment import load_experiment, run_experiment
    s, _ = _case(shipped, name)
    assert s["completed"] and s["experiment"] == name
    ref = run_experiment(load_experiment(name), "adrc-gpc").iae
    for a, b in bounds.items():
        assert s["iae"][a] < b, (a, s["iae"][a])
        # Same loop, same vehicle conditions, same noise draw; the IAE is on the vehicle's ground truth, so
        # it matches the in-process runner up to float32 on the wire.
        assert s["iae"][a] == pytest.approx(ref[a], rel=1e-2), (a, s["iae"][a], ref[a])
        # The estimate (ODOMETRY) carries the measurement noise, held 0.1 s as Simulink's block holds it.
        assert 0 < abs(s["iae_estimate"][a] - s["iae"][a]) < 0.01, (a, s["iae_estimate"][a], s["iae"][a])
    # Held that long the noise is inside the loops' bandwidth and the yaw loop follows it: its error on the
    # estimate is the smaller (about 0.015 against 0.022 rad s on the truth).
    assert s["iae_estimate"]["psi"] < 0.8 * s["iae"]["psi"]
    assert "ground truth" in s["iae_source"]
    assert (pathlib.Path(s["run_dir"]) / "truth.csv").read_text().startswith(
        "time_usec,x,y,z,phi,theta,psi,drag_x,drag_y,drag_z,dist_phi,dist_theta,dist_psi,z3_phi,z3_theta,z3_psi\n")
    cond = yaml.safe_load((pathlib.Path(s["run_dir"]) / "plan.yaml").read_text())["vehicle"]["conditions"]
    exp = load_experiment(name).conditions
    assert cond["disturbance"]["kind"] == "paper" and cond["perturbation"]["m"] == exp.perturbation.m
    assert cond["noise"]["position_power"] == exp.noise.position_power and cond["seed"] == exp.seed == s["seed"]


@pytest.mark.slow
def test_realistic_takeoff_square_land(shipped):
    """The realistic airframe's design flies the square to every criterion over the wire (ADRC-GPC, nothing
    overridden)."""
    s, log = _case(shipped, "square")
    assert s["completed"] and s["profile"] == "realistic" and s["controller"] == "adrc-gpc"
    assert [seg["type"] for seg in s["segments"]] == ["takeoff", "waypoints", "yaw", "land"]
    assert all(seg["passed"] for seg in s["segments"]), s["segments"]
    hold = s["segments"][1]["criteria"]
    assert hold["settle_error"]["limit"] == 0.05 and hold["tilt_pp"]["limit"] == 0.02
    for a in ("x", "y", "z"):
        assert s["iae"][a] < 4.0 and s["peak_error"][a] < 0.6, (a, s["iae"][a], s["peak_error"][a])
    assert s["time_in_offboard"] > 25.0
    assert "landed at" in log


def _one_line(capsys, code, *words):
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.startswith("adrc-sitl test: error:")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in out.err, out.err
    for w in words:
        assert w in lines[0], lines[0]


def test_bad_input_is_one_line_exit_2_and_flies_nothing(tmp_path, capsys, monkeypatch):
    runs = tmp_path / "runs"
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken.yaml"
    broken.write_text("segments: [\n")
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(yaml.safe_dump({"name": "u", "profile": "moon", "segments": [{"type": "hold"}]}))
    cases = [([str(tmp_path / "nowhere.yaml")], "nowhere.yaml"), ([str(empty)], "no *.yaml"),
             ([str(MISSIONS / "setpoint.yaml"), str(broken)], "broken.yaml"),
             ([str(unknown)], "moon"),
             ([str(MISSIONS / "setpoint.yaml"), "--jobs", "0"], "--jobs"),
             ([str(MISSIONS / "setpoint.yaml"), "--junit", str(tmp_path / "no" / "dir" / "r.xml")], "--junit")]
    for argv, word in cases:
        _one_line(capsys, cli.main(["test", *argv, "--out", str(runs)]), word)
    monkeypatch.setenv("ADRC_SITL_SPAWN", "spoon")
    _one_line(capsys, cli.main(["test", str(MISSIONS / "setpoint.yaml"), "--out", str(runs)]), "ADRC_SITL_SPAWN")
    assert not runs.exists()                  # nothing flown: every case's inputs are checked first


def _pytest(path: pathlib.Path, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    # The user's own suite: none of this project's pytest options (its two workers); the plugin comes from the
    # installed package's entry point.
    return subprocess.run([sys.executable, "-m", "pytest", str(path), "-o", "addopts=", "-p", "no:cacheprovider",
                           "-p", "no:xdist", "--rootdir", str(cwd), "-c", str(cwd / "pytest.ini")],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.slow
def test_the_example_passes_and_an_impossible_criterion_fails_by_name(tmp_path):
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    ok = _pytest(EXAMPLES / "test_hover_mission.py", tmp_path)
    assert ok.returncode == 0 and "2 passed" in ok.stdout, ok.stdout[-3000:] + ok.stderr[-2000:]
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(EXAMPLES / "test_hover_mission.py", copy)
    shutil.copy(_impossible_hover(tmp_path), copy / "hover.yaml")
    bad = _pytest(copy / "test_hover_mission.py", tmp_path)
    assert bad.returncode == 1 and "1 failed, 1 passed" in bad.stdout, bad.stdout[-3000:]
    assert "AssertionError: segment 2/3 hold: settle_error " in bad.stdout, bad.stdout[-3000:]


@pytest.mark.slow
def test_ctrl_c_ends_the_running_cases_and_starts_no_more(tmp_path):
    """The launches' children run in sessions of their own, so a terminal's Ctrl-C does not reach them: the
    runner ends them by PID, starts no further case, and exits 130 with the ended cases' folders kept."""
    import os
    import signal
    import time
    from sim_bridge.harness import default_sigint

    def child_pids(pid: int) -> list:
        """Children of any thread of ``pid`` (the runner starts each case's processes from a thread of its own)."""
        return [int(c) for t in os.listdir(f"/proc/{pid}/task")
                for c in open(f"/proc/{pid}/task/{t}/children").read().split()]
    missions = [str(MISSIONS / n) for n in ("square.yaml", "step.yaml", "square.yaml")]
    p = subprocess.Popen([sys.executable, "-m", "companion.cli", "test", *missions, "--out", str(tmp_path / "runs")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 30
        kids: list = []
        while time.monotonic() < deadline and len(kids) < 2:
            time.sleep(0.1)
            kids = child_pids(p.pid)
        assert len(kids) == 2, kids                     # one case flying: its vehicle and its companion
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130 and "interrupted" in err, err[-2000:]
    for pid in kids:
        assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z", pid
    cases = sorted((tmp_path / "runs").glob("*-test/*-*"))
    assert [c.name for c in cases] == ["01-square"], cases           # the others never started
    assert (cases[0] / "summary.json").exists()


@pytest.mark.slow
def test_the_position_esos_estimate_reaches_the_ground_station(shipped):
    """wind-hold, flown by the runner over MAVLink: the companion sends its position loop's ADRC_ESO_STATE (its own
    system and component) and the vehicle forwards it to the ground-station link (gcs.tlog); its z3 is the
    flight record's at the same time stamp, float32 on the wire; its disturbance is that z3 times the vehicle's
    SIH_MASS (the x500's mass), the force in newtons, and its external force the external-force observer's
    estimate times it."""
    from companion.airframe import load_airframe
    from companion.offboard.client import COMPANION_COMPID, COMPANION_SYSID
    from companion.offboard.record import ROW_NAMES, read_flight_csv
    from mavlink_defs.tlog import read_tlog
    s, _ = _case(shipped, "wind-hold")
    run = pathlib.Path(s["run_dir"])
    eso = [m for _, m in read_tlog(run / "gcs.tlog") if m.get_type() == "ADRC_ESO_STATE"
           and (m.get_srcSystem(), m.get_srcComponent()) == (COMPANION_SYSID, COMPANION_COMPID)]
    assert len(eso) > 100 and all(m.controller == 0 for m in eso)          # 10 Hz over the flight, ADRC-GPC
    rows = {int(r[ROW_NAMES.index("time_usec")]): r for r in read_flight_csv(run / "flight.csv")}
    z3 = [ROW_NAMES.index(f"z3_{a}") for a in "xyz"]
    ext = [ROW_NAMES.index(f"ext_{a}") for a in "xyz"]
    matched = [(m, rows[m.time_usec]) for m in eso if m.time_usec in rows]
    assert len(matched) > 100
    mass = json.loads((run / "companion.json").read_text())["vehicle"]["SIH_MASS"]
    assert mass == pytest.approx(load_airframe("x500").mass, rel=1e-6)
    for m, r in matched:
        assert list(m.z3) == pytest.approx([r[i] for i in z3], rel=1e-6, abs=1e-6)
        assert list(m.disturbance) == pytest.approx([mass * v for v in m.z3], rel=1e-6, abs=1e-6)
        assert list(m.external) == pytest.approx([mass * r[i] for i in ext], rel=1e-6, abs=1e-5)
    # In the wind the disturbance estimate is not small: the mean wind's drag is about 0.3 m/s^2 on y.
    assert max(abs(m.z3[1]) for m, _ in matched) > 0.1
    assert max(abs(m.external[1]) for m, _ in matched) > 0.2


def test_identify_reads_the_x500_identify_run_folder_and_its_offboard_log(shipped, tmp_path, capsys):
    """x500-identify, flown by the runner over MAVLink (vehicle and companion processes, lockstep): the run folder
    and the offboard link's telemetry log give the same model (``adrc-sitl identify``)."""
    import numpy as np
    from companion.offboard.record import ROW_NAMES, read_flight_csv
    from companion.tuning.inner import load_inner_model
    s, _ = _case(shipped, "x500-identify")
    run = pathlib.Path(s["run_dir"])
    assert cli.main(["identify", str(run), "--json", "--out", str(tmp_path / "m.yaml")]) == 0
    folder = json.loads(capsys.readouterr().out)
    rows = np.asarray(read_flight_csv(run / "flight.csv"), float)
    t0 = rows[np.flatnonzero(rows[:, ROW_NAMES.index("segment")] == 1)[0], ROW_NAMES.index("time_usec")] * 1e-6 + 3.0
    assert cli.main(["identify", str(run / "companion.tlog"), "--window", f"{t0:.3f},{t0 + 40.0:.3f}", "--band",
                     "0.8,15", "--json"]) == 0
    tlog = json.loads(capsys.readouterr().out)
    for axis in ("roll", "pitch", "thrust"):
        a, b = folder["axes"][axis]["params"], tlog["axes"][axis]["params"]
        assert a["K"] == pytest.approx(b["K"], rel=0.02)
        assert folder["axes"][axis]["max_gain_error_db"] < 1.0
    assert [c.name for c in load_inner_model(tmp_path / "m.yaml").channels] == ["roll", "pitch", "thrust"]


@pytest.mark.slow
def test_the_attitude_esos_follow_eq_50_in_the_disturbance_case(shipped):
    """disturbance (the paper's Table 3 experiment over MAVLink): truth.csv carries eq. (50)'s disturbance the
    vehicle applied and its attitude ESOs' z3, every period.  Yaw follows it (rho >= 0.95 from 1 s into the
    mission on; measured 0.97); roll and pitch only through the experiment's measurement noise (their d is +-1 to
    +-2 rad/s^2 under a z3 the noise moves by several): positive, far from 1 (measured 0.12 and 0.14).
    attitude-disturbance.png draws the three."""
    import numpy as np

    from companion.offboard.record import read_flight_csv
    from sim_bridge.launch.report import (SETTLED_S, attitude_disturbance_figure, attitude_disturbance_series,
                                          read_truth_csv)
    from sim_bridge.truth import ATTITUDE_DISTURBANCE_COLUMNS
    from sim_bridge.robustness import mission_plan
    _, doc, _ = shipped
    run = pathlib.Path(next(c for c in doc["cases"] if c["name"] == "disturbance")["run_dir"])
    truth = read_truth_csv(run / "truth.csv", ATTITUDE_DISTURBANCE_COLUMNS)
    assert len(truth) > 1000 and max(abs(v[2]) for v in truth.values()) > 2.0
    t, a, est = attitude_disturbance_series(truth, read_flight_csv(run / "flight.csv"))
    k = t >= SETTLED_S
    assert k.sum() > 1700                                # every period of the 10 s experiment after the first
    rho = [float(np.corrcoef(a[k, i], est[k, i])[0, 1]) for i in range(3)]
    assert rho[2] >= 0.95 and 0.0 < rho[0] < 0.8 and 0.0 < rho[1] < 0.8, rho
    fig = attitude_disturbance_figure((t, a, est), mission_plan("disturbance", "adrc-gpc", None).flight)
    notes = [x.get_text() for ax in fig.axes for x in ax.texts if x.get_gid() == "rho-note"]
    assert len(notes) == 3 and notes[2].startswith(f"Pearson rho {rho[2]:.3f}")
