"""A companion killed in flight and started again takes the vehicle over where it is: the take-off becomes a
hold at its altitude, the landing goes to the real ground, and nothing disarms in the air."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import yaml

from sim_bridge.harness import VehicleProcess, free_udp_port


def _mission(tmp_path, hold: float):
    p = tmp_path / f"m{hold:g}.yaml"
    p.write_text(yaml.safe_dump({
        "name": "hop", "profile": "realistic", "limits": {"thrust": [0.0, 0.8], "tilt_max": 0.2},
        "segments": [{"type": "takeoff", "altitude": 1.5, "speed": 1.0, "settle": 1.0},
                     {"type": "hold", "duration": hold}, {"type": "land", "speed": 0.5, "timeout": 15.0}]}))
    return p


def _companion(mission, port, result):
    return subprocess.Popen([sys.executable, "-m", "companion.cli", "companion", "--mission", str(mission),
                             "--connect", f"udpin:127.0.0.1:{port}", "--result", str(result)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_restarted_companion_takes_over_in_the_air_and_lands_on_the_ground(tmp_path):
    port, gcs = free_udp_port(), free_udp_port()
    cfg = tmp_path / "v.yaml"
    cfg.write_text("lockstep_timeout: 0.3\nparams: {COM_OF_LOSS_T: 1.0, COM_FAIL_ACT_T: 2.0}\n")
    vp = VehicleProcess(["--profile", "realistic", "--lockstep", "--config", cfg, "--truth-csv",
                         tmp_path / "truth.csv", "--offboard-url", f"udpout:127.0.0.1:{port}",
                         "--gcs-url", f"udpout:127.0.0.1:{gcs}"])
    first = second = None
    try:
        first = _companion(_mission(tmp_path, 300.0), port, tmp_path / "first.json")
        deadline = time.monotonic() + 30
        for line in first.stderr:                      # until it has taken off and holds
            if "segment 2/3 hold" in line or time.monotonic() > deadline:
                break
        time.sleep(0.5)
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
        time.sleep(1.0)                                 # the vehicle's failsafe holds it in the air
        second = _companion(_mission(tmp_path, 3.0), port, tmp_path / "second.json")
        out, err = second.communicate(timeout=120)
        assert second.returncode == 0, err[-3000:]
        assert "the vehicle is in the air" in err, err[-3000:]
        assert "disarming" in err and "handing over" not in err
        result = json.loads((tmp_path / "second.json").read_text())
        assert result["completed"]
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
        vp.stop()
    rows = [line.split(",") for line in (tmp_path / "truth.csv").read_text().splitlines()[1:]]
    z = [float(r[3]) for r in rows]
    assert max(z) > 1.2 and abs(z[-1]) < 0.05                # it flew, and it ended on the ground
    assert all(math.isfinite(v) for v in z)
