"""What a launch reports: the summary (summary.json and ``--json``), the results table, the figures.

IAE (eq. (49)) and peak error are computed on the vehicle's ground truth
(``truth.csv``, matched to the flight record by time stamp), as the
in-process runner does, and also on the estimate the companion flew on
(ODOMETRY, with the configured noise).
"""
from __future__ import annotations

import json
import math
import pathlib

from companion.metrics import AXES, LABELS, error_metrics
from companion.offboard import EXIT_CODES, ROW_NAMES, flight_metrics, read_flight_csv
from sim_bridge.launch.processes import EXIT_COMPANION_DIED, EXIT_TIMEOUT, EXIT_VEHICLE_DIED
from sim_bridge.paper import PAPER_IAE
from sim_bridge.server import TRUTH_COLUMNS

__all__ = ["summarize", "format_table", "read_truth_csv", "truth_metrics", "plots", "LAUNCH_EXIT_CODES"]

LAUNCH_EXIT_CODES = dict(EXIT_CODES)
LAUNCH_EXIT_CODES.update({2: "bad input, or the vehicle would not start", EXIT_VEHICLE_DIED: "vehicle process ended",
                          EXIT_COMPANION_DIED: "companion process crashed or was killed", EXIT_TIMEOUT: "timeout"})


def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_truth_csv(path) -> dict:
    """time_usec -> true (x, y, z, psi) from the vehicle's ``--truth-csv``; {} when absent or unreadable."""
    try:
        lines = pathlib.Path(path).read_text().split("\n")
    except OSError:
        return {}
    if not lines or lines[0].split(",") != list(TRUTH_COLUMNS):
        return {}
    out = {}
    for line in lines[1:]:
        vals = line.split(",")
        if len(vals) != len(TRUTH_COLUMNS):
            continue          # a last line cut short
        try:
            t, x, y, z, _, _, psi = (float(v) for v in vals)
        except ValueError:
            continue
        out[int(t)] = (x, y, z, psi)
    return out


def truth_metrics(rows, truth: dict, T: float) -> dict | None:
    """IAE and peak error of the flight on the vehicle's true pose, matched by time stamp; None without truth."""
    import numpy as np
    if not rows or not truth:
        return None
    t_col = ROW_NAMES.index("time_usec")
    ref_cols = [ROW_NAMES.index(f"ref_{a}") for a in AXES]
    matched = [(r, truth[int(r[t_col])]) for r in rows if int(r[t_col]) in truth]
    if len(matched) < len(rows):
        return None           # the record does not cover the flight: do not mix sources
    ref = np.asarray([[r[c] for c in ref_cols] for r, _ in matched])
    return error_metrics(ref, np.asarray([tr for _, tr in matched]), T)


def _paper_iae(plan):
    exp = plan.experiment
    if exp is None or exp.paper_table is None:
        return None
    return PAPER_IAE.get(exp.paper_table, {}).get(LABELS[plan.controller])


def summarize(plan, run_dir: pathlib.Path, files, out, t_launch: float, t_end: float) -> tuple[dict, list]:
    """The summary of a finished run (and the flight record's rows, for the figures)."""
    comp = _read_json(run_dir / files.companion_result) or out.result_line
    code, outcome, crc = out.code, out.text, out.companion_exit
    if code is None:
        # The companion ended the flight on its own.
        if comp is not None and crc == comp.get("exit_code"):
            code = crc
            outcome = comp.get("reason", EXIT_CODES.get(crc, ""))
        elif crc is not None and crc < 0:
            outcome, code = f"companion process killed by signal {-crc}", EXIT_COMPANION_DIED
        else:
            outcome, code = f"companion process ended with exit {crc} without a result", EXIT_COMPANION_DIED
    rows = read_flight_csv(run_dir / files.csv)
    T = plan.control.T
    metrics = flight_metrics(rows, T) if comp is None else {k: comp[k] for k in ("iae", "peak_error", "duration",
                                                                                  "samples") if k in comp}
    truth = truth_metrics(rows, read_truth_csv(run_dir / files.truth), T)
    epoch = (comp or {}).get("epoch", {})
    start_t, end_t = epoch.get("mission_start"), epoch.get("mission_end")
    summary = {
        "mission": plan.mission.name, "completed": code == 0, "exit_code": code, "outcome": outcome,
        "iae": (truth or metrics).get("iae"), "paper_iae": _paper_iae(plan),
        "peak_error": (truth or metrics).get("peak_error"),
        "iae_source": ("the vehicle's ground truth (truth.csv), as the in-process runner" if truth else
                       "the vehicle's estimate (ODOMETRY, with the configured measurement noise)"),
        "iae_estimate": metrics.get("iae"),
        "segments": comp.get("segments", []) if comp else [],
        "time_in_offboard": comp.get("time_in_offboard") if comp else (len(rows) * T if rows else 0.0),
        "controller": plan.controller, "profile": plan.profile, "lockstep": not plan.realtime,
        "experiment": plan.mission.experiment,
        "seed": plan.vehicle.conditions.seed,
        "samples": metrics.get("samples", len(rows)),
        "timing": {
            "startup_s": (start_t - t_launch) if start_t else None,
            "vehicle_ready_s": (out.vehicle_ready - t_launch) if out.vehicle_ready else None,
            "flight_wall_s": (end_t - start_t) if start_t and end_t else None,
            "total_wall_s": t_end - t_launch,
        },
        "processes": {"vehicle": {"pid": out.vehicle_pid, "exit": out.vehicle_exit, "argv": out.vehicle_argv},
                      "companion": {"pid": out.companion_pid, "exit": crc, "argv": out.companion_argv}},
        "companion": {k: comp[k] for k in ("latency_us", "states_received", "setpoints_sent", "saturated_steps",
                                           "thrust_clamped", "rejected_inbound", "foreign_datagrams", "signed", "modes",
                                           "vehicle")
                      if comp and k in comp},
        "files": {k: v for k, v in files.as_dict().items() if (run_dir / v).exists() or k == "summary"},
        "run_dir": str(run_dir),
    }
    return summary, rows


def plots(rows, run_dir: pathlib.Path, plan, err) -> list[str]:
    """position.png, commands.png and track.png of a flight record; [] (and a note) without matplotlib."""
    from companion.plots import PlotsUnavailable, pyplot, save_figure
    import numpy as np
    try:
        plt = pyplot()
    except PlotsUnavailable as exc:
        print(f"launch: {exc}", file=err)
        return []
    col = {n: i for i, n in enumerate(ROW_NAMES)}
    a = np.asarray(rows)
    t = a[:, col["t"]]
    name = plan.mission.name
    out = []
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, axis, lab in zip(axes, AXES, ("x (m)", "y (m)", "z (m)", "psi (rad)")):
        ax.plot(t, a[:, col[f"ref_{axis}"]], "k--", lw=1.2, label="reference")
        ax.plot(t, a[:, col[axis]], lw=1.0, label=LABELS[plan.controller])
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("mission time (s)")
    out.append(save_figure(fig, run_dir / "position.png",
                           f"{name}: reference and state (paper frame, z up), over MAVLink").name)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, a[:, col["U1"]], lw=1.0)
    axes[0].set_ylabel("U1 (m/s^2)")
    for n in ("phi_d", "phi", "theta_d", "theta"):
        axes[1].plot(t, a[:, col[n]], lw=1.0 if n.endswith("_d") else 0.8, label=n)
    axes[1].set_ylabel("rad")
    axes[1].legend(fontsize=8, ncol=4)
    axes[2].plot(t, a[:, col["thrust"]], lw=1.0)
    axes[2].set_ylabel("thrust (normalized)")
    axes[2].set_xlabel("mission time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    out.append(save_figure(fig, run_dir / "commands.png", f"{name}: commands sent (SET_ATTITUDE_TARGET)").name)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot()
    ax.plot(a[:, col["ref_y"]], a[:, col["ref_x"]], "k--", lw=1.2, label="reference")
    ax.plot(a[:, col["y"]], a[:, col["x"]], lw=1.0, label="flown")
    ax.set_xlabel("y (m, West)")
    ax.set_ylabel("x (m, North)")
    ax.invert_xaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    out.append(save_figure(fig, run_dir / "track.png", f"{name}: track seen from above").name)
    return out


def format_table(summary: dict) -> str:
    """The results table: IAE per axis (and the paper's, where there is one), peak error, time in offboard."""
    iae = summary.get("iae") or {}
    peak = summary.get("peak_error") or {}
    paper = summary.get("paper_iae")
    head = f"{'axis':5s} {'IAE':>9s}"
    if paper:
        head += f" {'paper':>9s} {'rel.err':>8s}"
    head += f" {'peak |e|':>9s}"
    lines = [f"mission {summary['mission']} ({summary['controller']}, {summary['profile']}, "
             f"{'lockstep' if summary['lockstep'] else 'real time'}): "
             f"{'completed' if summary['completed'] else 'NOT completed'} - {summary['outcome']}", head]

    def num(d, a):   # a missing or null figure (no flight) shows as nan
        v = d.get(a)
        return math.nan if v is None else v

    for a in AXES:
        v = num(iae, a)
        row = f"{a:5s} {v:9.4f}"
        if paper:
            pv = num(paper, a)
            rel = (v - pv) / pv if pv else math.nan
            row += f" {pv:9.4f} {rel:+8.1%}"
        row += f" {num(peak, a):9.4f}"
        lines.append(row)
    t = summary.get("timing", {})
    lines.append(f"time in offboard {summary.get('time_in_offboard', 0.0):.2f} s; "
                 f"start-up {_s(t.get('startup_s'))}, flight {_s(t.get('flight_wall_s'))} wall")
    lines.append(f"run folder: {summary['run_dir']}")
    return "\n".join(lines)


def _s(v) -> str:
    return "-" if v is None else f"{v:.2f} s"
