"""Flights through an impaired link: vehicle, ``adrc-sitl netem`` and companion as three processes.

:func:`fly_through` flies a mission once (lockstep or real time) with the proxy between the vehicle's
offboard link and the companion, or straight when ``netem_args`` is None; :func:`grid` (``adrc-sitl bench
--suite link``, not in the default suites: about 3 minutes) flies the paper's circle mission in real time
over a grid of loss and delay (jitter half the delay) and reports completion, the IAE and its ratio to
the clean run.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["fly_through", "grid", "LOSSES", "DELAYS_MS"]

LOSSES = (0.0, 0.05, 0.2, 0.5)
DELAYS_MS = (0.0, 10.0, 50.0)


def fly_through(mission: str, workdir, netem_args=None, realtime: bool = False, profile: str = "paper",
                vehicle_args=(), timeout: float = 180.0) -> tuple[dict, float, int]:
    """(the companion's result, wall seconds of the companion, its exit code)."""
    from mavlink_defs.connection import free_udp_port
    from sim_bridge.harness import VehicleProcess
    workdir = Path(workdir)
    c_port, g_port = free_udp_port(), free_udp_port()
    to_vehicle = c_port if netem_args is None else free_udp_port()
    vp = VehicleProcess(["--profile", profile, "--realtime" if realtime else "--lockstep", *vehicle_args,
                         "--offboard-url", f"udpout:127.0.0.1:{to_vehicle}", "--gcs-url", f"udpout:127.0.0.1:{g_port}"])
    net = None
    try:
        if netem_args is not None:
            net = subprocess.Popen([sys.executable, "-m", "companion.cli", "netem", "--listen",
                                    f"127.0.0.1:{to_vehicle}", "--to", f"127.0.0.1:{c_port}", *map(str, netem_args)],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            line = net.stdout.readline()
            if not line.startswith("READY"):
                raise RuntimeError(f"netem did not start: {line!r} {net.stderr.read()[-500:]}")
        result = workdir / f"result-{to_vehicle}.json"
        t0 = time.monotonic()
        comp = subprocess.run([sys.executable, "-m", "companion.cli", "companion", "--mission", str(mission),
                               "--connect", f"udpin:127.0.0.1:{c_port}", "--result", str(result)],
                              capture_output=True, text=True, timeout=timeout)
        wall = time.monotonic() - t0
        doc = json.loads(result.read_text()) if result.exists() else {}
        return doc, wall, comp.returncode
    finally:
        if net is not None:
            net.terminate()
            net.wait(10)
        vp.stop()


def grid(repeat: int = 1, mission: str = "circle") -> dict:
    """Real-time flights of ``mission`` over :data:`LOSSES` x :data:`DELAYS_MS` (jitter half the delay)."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        clean, _, _ = fly_through(mission, tmp, None, realtime=True)
        base = clean.get("iae", {}).get("x")
        for loss in LOSSES:
            for delay in DELAYS_MS:
                args = ["--loss", loss, "--delay", delay, "--jitter", delay / 2, "--seed", 1]
                doc, wall, code = fly_through(mission, tmp, args, realtime=True)
                iae_x = doc.get("iae", {}).get("x")
                out[f"loss{loss:g}_delay{delay:g}ms"] = {
                    "completed": bool(doc.get("completed")), "exit_code": code,
                    "iae_x": iae_x, "iae_ratio": (iae_x / base) if iae_x is not None and base else None,
                    "wall_s": wall}
                print(f"  loss {loss:4.0%} delay {delay:4.0f} +- {delay / 2:4.0f} ms: exit {code}, "
                      f"IAE x {iae_x if iae_x is None else round(iae_x, 4)}", file=sys.stderr, flush=True)
    return out
