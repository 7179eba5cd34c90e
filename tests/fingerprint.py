"""Fingerprints of the designs and flights that must not depend on the machine.

``python tests/fingerprint.py [--parts a,b,...] [--out DIR]`` prints one JSON object, part -> SHA-256 of
its bytes.  Run it under different ``OPENBLAS_CORETYPE``, ``OPENBLAS_NUM_THREADS`` and
``NPY_DISABLE_CPU_FEATURES`` settings (they must be set before numpy is imported, so each setting is a
process of its own): equal fingerprints mean equal bytes.  Parts:

* ``designs``: the GPC (eq. 27-34), ESO (eq. 9-11) and constrained-GPC designs of the paper's and the
  realistic airframe's loops;
* ``experiments``: the in-process runs of the paper's set-point and circle experiments (every law,
  the whole record);
* ``montecarlo``: ``adrc-sitl montecarlo --experiment setpoint --controller adrc-gpc --vehicles 200
  --seed 2026 --json`` without its ``run`` key (where and how fast it ran): the law whose draws tumble,
  7 % of them past the mission's bound, so the most sensitive to one bit;
* ``reproduce``: ``adrc-sitl reproduce --table 3 --seed 1 --json`` (the tables);
* ``tracking``: the in-process flight of the shipped ``circle-track`` mission with ADRC-GPC previewing its
  paths (``gpc.preview``: the window, its bounded reference input, the linear fast path) up to 25 s in, its
  flight record;
* ``launch-setpoint``, ``launch-circle``: ``flight.csv`` of ``adrc-sitl launch --mission NAME`` (two
  processes over MAVLink, lockstep), its ``time_usec`` counted from the mission's first state (the arm
  time follows the wall-clock pre-arm handshake).
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import pathlib
import sys
import tempfile

PARTS = ("designs", "experiments", "montecarlo", "reproduce", "tracking", "launch-setpoint", "launch-circle")


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _cli(argv) -> str:
    from companion.cli import main
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        rc = main(list(argv))
    if rc != 0:
        raise SystemExit(f"fingerprint: {' '.join(argv)} exited {rc}")
    return out.getvalue()


def designs() -> bytes:
    import numpy as np

    from companion.config import airframe_layers, resolve_control
    from companion.control.constrained import design_constrained_gpc
    from companion.control.eso import design_eso
    from companion.control.gpc import design_gpc

    parts = []
    for profile in ("paper", "realistic"):              # the paper's values, and the realistic airframe's design
        control = resolve_control(airframe_layers(profile))
        for loop in (control.attitude, control.position):
            T, g, e = control.T, loop.gpc, loop.eso
            d = design_gpc(T, g.N, g.Nu, g.lam, g.alpha)
            parts.append(d.h.tobytes() + d.preview_gains.tobytes() + d.feedforward_gains.tobytes()
                         + np.array(d.T_poly + (d.P,) + d.Q_poly).tobytes())
            for disc in ("zoh-current", "euler"):
                if disc == "zoh-current" or e.omega_o * T < 2:
                    o = design_eso(e.omega_o, e.b0, T, disc)
                    parts.append(np.array([*np.ravel(o.Phi), *o.Gamma, *o.L]).tobytes())
            if g.Nu <= 60:
                q = design_constrained_gpc(d, du_max=1.0)
                parts += [q.M.tobytes(), q.Minv.tobytes(), q.K_y.tobytes(), q.W.tobytes(), q.S.tobytes()]
    return b"".join(parts)


def experiments() -> bytes:
    from sim_bridge.experiment import run_experiment
    from sim_bridge.reproduce import load_configs

    parts = []
    for exp in load_configs(tables=(2, 4)):          # the set-point and the circle experiments
        for controller in ("adrc-gpc", "adrc", "pid"):
            rec = run_experiment(exp, controller=controller)
            parts.append(rec.t.tobytes() + rec.state.tobytes() + rec.measured.tobytes() + rec.command.tobytes())
    return b"".join(parts)


def tracking() -> bytes:
    import numpy as np

    from sim_bridge.inprocess import fly_mission
    from sim_bridge.robustness import mission_plan

    plan = mission_plan("circle-track", "adrc-gpc", None)
    # The take-off, the hold and the circle's first 18 s: its start (a kink, the bounded input) and the path (the
    # linear map), a third of the whole flight.
    f = fly_mission(plan.flight, plan.vehicle, max_time=25.0, hover_as_read=True)
    return np.array(f.control.rows, dtype=float).tobytes() + json.dumps(f.control.outcomes, sort_keys=True).encode()


def montecarlo() -> bytes:
    report = json.loads(_cli(["montecarlo", "--experiment", "setpoint", "--controller", "adrc-gpc", "--vehicles",
                              "200", "--seed", "2026", "--json"]))
    report.pop("run")
    return json.dumps(report, sort_keys=True).encode()


def reproduce() -> bytes:
    with tempfile.TemporaryDirectory() as out:
        report = json.loads(_cli(["reproduce", "--table", "3", "--seed", "1", "--json", "--jobs", "1",
                                  "--no-plots", "--out", out]))
    return json.dumps(report.get("tables"), sort_keys=True).encode()


def launch(mission: str) -> bytes:
    """flight.csv, its ``time_usec`` column counted from the first row: the vehicle's clock when the mission
    starts depends on how long the pre-arm handshake took in wall time, the flight itself does not."""
    with tempfile.TemporaryDirectory() as out:
        summary = json.loads(_cli(["launch", "--mission", mission, "--no-plots", "--gcs-url", "none", "--json",
                                   "--out", out]))
        lines = pathlib.Path(summary["run_dir"], "flight.csv").read_text().splitlines()
    col = lines[0].split(",").index("time_usec")
    t0 = int(lines[1].split(",")[col])
    rows = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[col] = str(int(cells[col]) - t0)
        rows.append(",".join(cells))
    return "\n".join(rows).encode()


def fingerprint(parts) -> dict:
    makers = {"designs": designs, "experiments": experiments, "montecarlo": montecarlo, "reproduce": reproduce,
              "tracking": tracking, "launch-setpoint": lambda: launch("setpoint"),
              "launch-circle": lambda: launch("circle")}
    return {p: _digest(makers[p]()) for p in parts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="designs,experiments,montecarlo",
                    help=f"comma-separated parts of {', '.join(PARTS)} (default designs,experiments,montecarlo)")
    args = ap.parse_args(argv)
    parts = [p for p in args.parts.split(",") if p]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        print(f"fingerprint: --parts: unknown {', '.join(unknown)}; allowed {', '.join(PARTS)}", file=sys.stderr)
        return 2
    print(json.dumps(fingerprint(parts)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
