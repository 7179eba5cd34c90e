"""Lockstep through an impaired link (``adrc-sitl netem``): loss and delay cost wall time, not the result."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest
import yaml

from sim_bridge.harness import VehicleProcess, free_udp_port
from sim_bridge.bench.link import fly_through
from sim_bridge.netem import Impairment


def test_impairment_decisions_are_seeded_and_do_what_they_say():
    a = Impairment(loss=0.3, delay_ms=10, jitter_ms=5, duplicate=0.2, reorder=0.1, outages=[(1.0, 0.5)], seed=4)
    b = Impairment(loss=0.3, delay_ms=10, jitter_ms=5, duplicate=0.2, reorder=0.1, outages=[(1.0, 0.5)], seed=4)
    da = [a.decide(0.1) for _ in range(5000)]
    assert da == [b.decide(0.1) for _ in range(5000)]
    n = len(da)
    assert 0.25 < sum(1 for d in da if not d) / n < 0.35
    assert 0.15 < sum(1 for d in da if len(d) == 2) / sum(1 for d in da if d) < 0.25
    flat = [x for d in da for x in d]
    assert min(flat) >= 0.005 - 1e-12 and max(flat) <= 0.015 + 0.011 + 1e-12
    assert a.decide(1.2) == [] and a.decide(1.49) == []
    assert Impairment(seed=1).decide(0.0) == [0.0]


def _mission(tmp_path):
    p = tmp_path / "step.yaml"
    p.write_text(yaml.safe_dump({"name": "step", "profile": "paper", "limits": None,
                                 "segments": [{"type": "step", "position": [0.1, -0.1, 0.1], "psi": 0.05,
                                               "duration": 1.5, "accept": {"settle_error": 1.0, "settle_yaw": 1.0, "tilt_pp": 3.0, "max_tilt": 3.0}}]}))
    return p


def _fly(tmp_path, name, netem_args=None):
    doc, wall, code = fly_through(str(_mission(tmp_path)), tmp_path, netem_args)
    assert code == 0, (name, code, doc)
    return doc, wall


@pytest.mark.slow
def test_lockstep_through_5_percent_loss_and_10_ms_delay_flies_the_clean_run(tmp_path):
    """Every lost state or set-point is recovered within milliseconds (the vehicle sends the state again, the
    companion answers it again), and every command takes effect in the period after the state it was sent
    at (the answer waits for its acknowledgement), so the flight is the clean one to the last digit."""
    clean, wall_clean = _fly(tmp_path, "clean")
    lossy, wall_lossy = _fly(tmp_path, "lossy", ["--loss", "0.05", "--delay", "10", "--seed", "7"])
    assert lossy["completed"] and clean["completed"]
    assert lossy["iae"] == clean["iae"] and lossy["peak_error"] == clean["peak_error"], (lossy, clean)
    # 300 periods, each at least one 20 ms round trip: the loss adds milliseconds, not seconds.
    assert wall_lossy < wall_clean + 300 * 0.05, (wall_clean, wall_lossy)


@pytest.mark.slow
def test_an_outage_longer_than_com_of_loss_t_holds_then_lands_and_the_companion_reports_it(tmp_path):
    """Real time, realistic profile, through netem with a 4 s outage in the middle of a hold: the vehicle's
    failsafe holds, then lands (COM_OBL_RC_ACT 4) on the ground; the companion reports the loss (exit 3)."""
    c_port, g_port, to_vehicle = free_udp_port(), free_udp_port(), free_udp_port()
    cfg = tmp_path / "v.yaml"
    cfg.write_text("params: {COM_OF_LOSS_T: 1.0, COM_FAIL_ACT_T: 1.0, COM_OBL_RC_ACT: 4, MPC_LAND_SPEED: 1.5,"
                   " COM_DISARM_LAND: 0.5}\n")
    mission = tmp_path / "hop.yaml"
    mission.write_text(yaml.safe_dump({
        "name": "hop", "profile": "realistic", "limits": {"thrust": [0.0, 0.8], "tilt_max": 0.2},
        "segments": [{"type": "takeoff", "altitude": 1.5, "speed": 1.0, "settle": 0.5},
                     {"type": "hold", "duration": 30.0}, {"type": "land"}]}))
    vp = VehicleProcess(["--profile", "realistic", "--realtime", "--config", cfg, "--truth-csv",
                         tmp_path / "truth.csv", "--offboard-url", f"udpout:127.0.0.1:{to_vehicle}",
                         "--gcs-url", f"udpout:127.0.0.1:{g_port}"])
    net = subprocess.Popen([sys.executable, "-m", "companion.cli", "netem", "--listen", f"127.0.0.1:{to_vehicle}",
                            "--to", f"127.0.0.1:{c_port}", "--outage", "6:4"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert net.stdout.readline().startswith("READY")
        comp = subprocess.run([sys.executable, "-m", "companion.cli", "companion", "--mission", str(mission),
                               "--connect", f"udpin:127.0.0.1:{c_port}"], capture_output=True, text=True, timeout=60)
        assert comp.returncode == 3 and "feedback lost" in comp.stderr, comp.stderr[-2000:]
        time.sleep(6.0)                                   # the failsafe: hold 1 s, then land at 1.5 m/s
    finally:
        net.terminate()
        net.wait(10)
        vp.stop()
    rows = [line.split(",") for line in (tmp_path / "truth.csv").read_text().splitlines()[1:]]
    z = [float(r[3]) for r in rows]
    assert max(z) > 1.2 and abs(z[-1]) < 0.05, (max(z), z[-1])
