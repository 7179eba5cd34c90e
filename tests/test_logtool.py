"""``adrc-sitl log``: a .tlog of real frames of the project's dialect decoded to a summary, CSV and JSON Lines;
bad input gets one line and exit code 2; pymavlink reads the same log with the project's binding."""
from __future__ import annotations

import csv
import io
import json
import math
import pathlib
import random
import subprocess
import sys

import pytest
import yaml

from mavlink_defs import dialect
from mavlink_defs.connection import free_udp_port
from sim_bridge.harness import launch_json
from mavlink_defs.tlog import TlogWriter, read_tlog

MAVLOGDUMP = pathlib.Path(sys.executable).parent / "mavlogdump.py"
N_ESO = 5
Q = [0.5, -0.5, 0.5, -0.5]
TEXT = "hold, then land"


def _child(*argv, timeout=60):
    return subprocess.run([sys.executable, *map(str, argv)], check=False, capture_output=True, text=True,
                          timeout=timeout)


def _run(*args):
    """The real command line in a child process."""
    return _child("-m", "companion.cli", "log", *args)


def eso_arrays(i: int) -> dict:
    """Known values for the i-th ADRC_ESO_STATE (exact in float32)."""
    return {f: [i + k * 0.25 + j * 0.125 for j in range(3)] for k, f in enumerate(("z1", "z2", "z3", "u0"))}


@pytest.fixture
def tlog(tmp_path) -> pathlib.Path:
    """HEARTBEAT, then per step ODOMETRY and ADRC_ESO_STATE (time_usec = 10 ms * step), then a STATUSTEXT."""
    mod = dialect.load()
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "flight.tlog"
    w = TlogWriter(path)
    w.write(mod.MAVLink_heartbeat_message(mod.MAV_TYPE_QUADROTOR, mod.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(mav))
    for i in range(N_ESO):
        cov = [math.nan] + [0.0] * 20
        w.write(mod.MAVLink_odometry_message(10_000 * i, mod.MAV_FRAME_LOCAL_NED, mod.MAV_FRAME_BODY_FRD,
                                             1.0 + i, -2.0, -3.0, Q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov,
                                             0, 0, 100).pack(mav))
        a = eso_arrays(i)
        w.write(mod.MAVLink_adrc_eso_state_message(10_000 * i + 5, a["z1"], a["z2"], a["z3"], a["u0"],
                                                   mod.ADRC_ATT_CONTROLLER_ADRC).pack(mav))
    w.write(mod.MAVLink_statustext_message(mod.MAV_SEVERITY_INFO, TEXT.encode()).pack(mav))
    w.close()
    return path


def _nan_as_null(d: dict) -> dict:
    """A message's fields as the JSON lines give them: NaN as null (JSON has no NaN)."""
    def one(v):
        return None if isinstance(v, float) and math.isnan(v) else v
    return {k: [one(x) for x in v] if isinstance(v, list) else one(v) for k, v in d.items()}


def _jsonl(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines()]


def _one_error_line(r, *words):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("adrc-sitl log: error: ") and "Traceback" not in r.stderr
    assert all(w in lines[0] for w in words), lines[0]


# --------------------------------------------------------------------------- decoding

def test_every_eso_state_decoded_by_name_in_json_lines(tlog):
    r = _run(tlog, "--types", "adrc_eso_state", "--format", "json")
    assert r.returncode == 0, r.stderr
    rows = _jsonl(r.stdout)
    assert len(rows) == N_ESO
    for i, row in enumerate(rows):
        assert row["mavpackettype"] == "ADRC_ESO_STATE" and row["source_file"] == "flight.tlog"
        assert row["time_usec"] == 10_000 * i + 5
        assert {f: row[f] for f in ("z1", "z2", "z3", "u0")} == eso_arrays(i)
        assert row["controller"] == dialect.load().ADRC_ATT_CONTROLLER_ADRC
    stamps = [t for t, m in read_tlog(tlog) if m.get_type() == "ADRC_ESO_STATE"]
    assert [row["timestamp_us"] for row in rows] == stamps


def test_json_lines_of_every_type_parse_with_null_for_nan_and_text_for_char(tlog):
    r = _run(tlog, "--format", "json")
    assert r.returncode == 0, r.stderr
    rows = _jsonl(r.stdout)
    assert [x["mavpackettype"] for x in rows] == ["HEARTBEAT"] + ["ODOMETRY", "ADRC_ESO_STATE"] * N_ESO + ["STATUSTEXT"]
    odo = rows[1]
    assert odo["q"] == Q and odo["pose_covariance"][0] is None and odo["pose_covariance"][1:] == [0.0] * 20
    assert rows[-1]["text"] == TEXT


def test_csv_has_one_column_per_array_element(tlog):
    r = _run(tlog, "--types", "ADRC_ESO_STATE", "--format", "csv")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(io.StringIO(r.stdout)))
    header = r.stdout.splitlines()[0].split(",")
    assert header == ["timestamp_us", "source_file", "time_usec", *[f"{f}_{j}" for f in ("z1", "z2", "z3", "u0")
                                                                    for j in range(3)], "controller",
                      *[f"disturbance_{j}" for j in range(3)],
                      *[f"external_{j}" for j in range(3)]]             # the MAVLink 2 extension fields
    assert len(rows) == N_ESO
    for i, row in enumerate(rows):
        for f, values in eso_arrays(i).items():
            assert [float(row[f"{f}_{j}"]) for j in range(3)] == values
        assert row["source_file"] == "flight.tlog" and int(row["time_usec"]) == 10_000 * i + 5


def test_csv_of_odometry_quaternion_covariance_and_char_text(tlog, tmp_path):
    out = tmp_path / "csv"
    out.mkdir()
    r = _run(tlog, "--types", "odometry,statustext", "--format", "csv", "--out", out)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["ODOMETRY.csv", "STATUSTEXT.csv"]
    odo = list(csv.DictReader((out / "ODOMETRY.csv").open()))
    assert len(odo) == N_ESO
    assert [float(odo[0][f"q_{j}"]) for j in range(4)] == Q
    assert math.isnan(float(odo[0]["pose_covariance_0"])) and "pose_covariance_20" in odo[0]
    assert [float(row["x"]) for row in odo] == [1.0 + i for i in range(N_ESO)]
    (text,) = csv.DictReader((out / "STATUSTEXT.csv").open())
    assert text["text"] == TEXT


def test_table_lists_counts_and_with_types_the_rows(tlog):
    r = _run(tlog, "--format", "table")
    assert r.returncode == 0, r.stderr
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in r.stdout.splitlines()[1:] if ln.strip()}
    assert counts == {"ADRC_ESO_STATE": N_ESO, "HEARTBEAT": 1, "ODOMETRY": N_ESO, "STATUSTEXT": 1}
    r = _run(tlog, "--format", "table", "--types", "ADRC_ESO_STATE", "--time", "sim")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].split()[:5] == ["flight.tlog", "ADRC_ESO_STATE", str(N_ESO), "5", str(10_000 * (N_ESO - 1) + 5)]
    assert f"ADRC_ESO_STATE ({N_ESO} rows)" in lines and lines[-1].split()[:3] == [str(10_000 * (N_ESO - 1) + 5),
                                                                                    "flight.tlog", str(10_000 * (N_ESO - 1) + 5)]


def test_sim_time_is_the_message_time_or_the_last_seen(tlog):
    rows = _jsonl(_run(tlog, "--format", "json", "--time", "sim").stdout)
    assert rows[0]["mavpackettype"] == "HEARTBEAT" and rows[0]["timestamp_us"] is None
    assert [x["timestamp_us"] for x in rows[1:3]] == [0, 5]
    assert rows[-1]["mavpackettype"] == "STATUSTEXT" and rows[-1]["timestamp_us"] == rows[-2]["time_usec"]


def test_a_truncated_last_record_warns_once_and_decodes_the_whole_ones(tlog, tmp_path):
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(tlog.read_bytes()[:-7])
    r = _run(cut, "--format", "json")
    assert r.returncode == 0, r.stderr
    assert [x["mavpackettype"] for x in _jsonl(r.stdout)][-2:] == ["ODOMETRY", "ADRC_ESO_STATE"]
    assert len(_jsonl(r.stdout)) == 2 + 2 * N_ESO - 1
    warnings = r.stderr.strip().splitlines()
    assert len(warnings) == 1 and "cut.tlog" in warnings[0] and "truncated" in warnings[0]


# --------------------------------------------------------------------------- bad input

def test_unknown_type_names_it_and_writes_nothing(tlog, tmp_path):
    out = tmp_path / "out.json"
    r = _run(tlog, "--types", "ODOMETRY,ESO_STATE", "--out", out)
    _one_error_line(r, "--types ESO_STATE")
    assert r.stdout == "" and not out.exists()


@pytest.mark.parametrize("where", ["proc", "under_a_file"])
def test_unwritable_out_is_one_line_and_nothing_is_created(tlog, tmp_path, where):
    before = sorted(tmp_path.rglob("*"))
    out = pathlib.Path("/proc/adrc-sitl-log.json") if where == "proc" else tlog / "out.json"
    r = _run(tlog, "--format", "json", "--out", out)
    _one_error_line(r, f"--out {out}")
    assert r.stdout == "" and not out.exists() and sorted(tmp_path.rglob("*")) == before


def test_csv_of_several_types_needs_one_type_or_a_folder(tlog):
    _one_error_line(_run(tlog, "--format", "csv", "--types", "ODOMETRY,HEARTBEAT"), "--out DIR")
    _one_error_line(_run(tlog, "--format", "csv"), "--types NAME")


@pytest.mark.parametrize("content", [random.Random(1).randbytes(4096), b"not a log\n" * 50])
def test_a_file_that_is_not_a_tlog_is_one_line(tmp_path, content):
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(content)
    r = _run(bad, "--format", "json")
    _one_error_line(r, str(bad), "not a MAVLink telemetry log")
    assert r.stdout == ""


def test_a_missing_path_is_one_line(tmp_path):
    _one_error_line(_run(tmp_path / "none.tlog"), "no such file or folder")


# --------------------------------------------------------------------------- a real run, and pymavlink

def test_every_eso_state_of_a_launched_run_folder(tmp_path):
    """A 50 s lockstep flight: every ADRC_ESO_STATE of its tlogs decoded; the offboard link's tlogs (vehicle.tlog,
    companion.tlog) carry both streams (the vehicle's and the companion's) at their 10 Hz of simulated time (the
    GCS link's gcs.tlog follows the wall clock in lockstep)."""
    mission = tmp_path / "hold.yaml"
    mission.write_text(yaml.safe_dump({"name": "hold", "profile": "paper", "limits": None,
                                       "segments": [{"type": "hold", "duration": 50.0, "position": [1.0, 1.0, 1.0]}]}))
    code, summary, err = launch_json(["--mission", mission, "--no-plots", "--out", tmp_path / "runs",
                                      "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}"], timeout=60)
    assert code == 0, err[-3000:]
    run_dir = pathlib.Path(summary["run_dir"])
    r = _run(run_dir, "--types", "ADRC_ESO_STATE", "--format", "json")
    assert r.returncode == 0, r.stderr
    want = [(f.name, t, _nan_as_null(m.to_dict())) for f in sorted(run_dir.glob("*.tlog")) for t, m in read_tlog(f)
            if m.get_type() == "ADRC_ESO_STATE"]
    assert {name for name, _, _ in want} == {"companion.tlog", "vehicle.tlog", "gcs.tlog"}
    got = _jsonl(r.stdout)
    assert [(x.pop("source_file"), x.pop("timestamp_us"), x) for x in got] == want
    for name in ("vehicle.tlog", "companion.tlog"):
        msgs = [m for _, m in read_tlog(run_dir / name)]
        odom = [m.time_usec for m in msgs if m.get_type() == "ODOMETRY"]
        span = (max(odom) - min(odom)) * 1e-6
        # Two streams: the vehicle's attitude loop (system 1) over the whole run, and the companion's position loop
        # (system 245) over its mission (50 s), every 100 ms of simulated time.
        eso = {system: [m.time_usec for m in msgs if m.get_type() == "ADRC_ESO_STATE" and m.get_srcSystem() == system]
               for system in (1, 245)}
        assert span > 45 and abs(len(eso[1]) / span - 10.0) <= 0.1, (name, len(eso[1]), span)
        assert len(eso[245]) >= 495 and {b - a for a, b in zip(eso[245], eso[245][1:])} == {100000}, name


def test_pymavlink_reads_the_tlog_with_the_project_binding(tlog):
    script = ("import sys\n"
              "from pymavlink import mavutil\n"
              "from mavlink_defs import dialect\n"
              "mavutil.mavlink = dialect.load()\n"
              "log = mavutil.mavlink_connection(sys.argv[1])\n"
              "while (m := log.recv_match(type='ADRC_ESO_STATE')) is not None:\n"
              "    print(m.time_usec, *m.z1, *m.z2, *m.z3, *m.u0)\n")
    p = _child("-c", script, tlog)
    assert p.returncode == 0, p.stderr
    rows = [[float(v) for v in ln.split()] for ln in p.stdout.splitlines()]
    assert [r[0] for r in rows] == [10_000 * i + 5 for i in range(N_ESO)]
    assert [r[1:] for r in rows] == [[v for f in eso_arrays(i).values() for v in f] for i in range(N_ESO)]


def test_mavlogdump_with_the_binding_registered_as_a_pymavlink_dialect(tlog):
    script = ("import runpy, sys\n"
              "import pymavlink.dialects.v20 as v20\n"
              "from mavlink_defs import dialect\n"
              "sys.modules['pymavlink.dialects.v20.adrc_sitl'] = v20.adrc_sitl = dialect.load()\n"
              "sys.argv = sys.argv[1:]\n"
              "runpy.run_path(sys.argv[0], run_name='__main__')\n")
    p = _child("-c", script, MAVLOGDUMP, "--dialect", "adrc_sitl", "--types", "ADRC_ESO_STATE", tlog)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stdout.splitlines() if "ADRC_ESO_STATE {" in ln]
    assert len(lines) == N_ESO and "z1 : [4.0, 4.125, 4.25]" in lines[-1]
