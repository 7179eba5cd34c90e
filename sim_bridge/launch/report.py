"""What a launch reports: the summary (summary.json and ``--json``), the results table, the figures.

IAE (eq. (49)) and peak error are computed on the vehicle's ground truth
(``truth.csv``, matched to the flight record by time stamp), as the
in-process runner does, and also on the estimate the companion flew on
(ODOMETRY, with the configured noise).  IAE is in m·s for x, y, z and rad·s
for psi.

The figures (:func:`build_figures`, written by :func:`plots`) are drawn from
the flight record: position.png (reference and flown x, y, z, psi),
commands.png (U1, commanded and applied normalized thrust, each attitude angle
desired and flown) and track.png (from above, with the start and the direction
of travel).
"""
from __future__ import annotations

import json
import math
import pathlib

from companion.metrics import AXES, LABELS, error_metrics
from companion.offboard import EXIT_CODES, ROW_NAMES, flight_metrics, read_flight_csv
from sim_bridge.launch.processes import (
    EXIT_COMPANION_DIED,
    EXIT_TIMEOUT,
    EXIT_VEHICLE_DIED,
)
from sim_bridge.paper import PAPER_IAE
from sim_bridge.truth import ATTITUDE_DISTURBANCE_COLUMNS, DRAG_COLUMNS, POSE_COLUMNS, TRUTH_VERSIONS

__all__ = [
    "LAUNCH_EXIT_CODES",
    "build_figures",
    "format_table",
    "plots",
    "read_truth_csv",
    "read_truth_groups",
    "summarize",
    "truth_metrics",
]

LAUNCH_EXIT_CODES = dict(EXIT_CODES)
LAUNCH_EXIT_CODES.update({2: "bad input, or the vehicle would not start", EXIT_VEHICLE_DIED: "vehicle process ended",
                          EXIT_COMPANION_DIED: "companion process crashed or was killed", EXIT_TIMEOUT: "timeout"})


def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_truth_csv(path, columns=POSE_COLUMNS) -> dict:
    """time_usec -> the true ``columns`` (default the pose x, y, z, psi) from the vehicle's ``--truth-csv``; {}
    when absent or unreadable."""
    return read_truth_groups(path, columns)[0]


def read_truth_groups(path, *groups) -> list[dict]:
    """One read of the vehicle's ``--truth-csv`` for several column groups: per group, time_usec -> its columns
    ({} for a group the file's version lacks, and for every group when the file is absent or unreadable)."""
    try:
        lines = pathlib.Path(path).read_text().split("\n")
    except OSError:
        return [{} for _ in groups]
    header = lines[0].split(",") if lines else []
    # A file from before the drag (or the eq. (50)) columns has the pose alone (or the pose and the drag).
    if tuple(header) not in TRUTH_VERSIONS:
        return [{} for _ in groups]
    present = [all(c in header for c in cols) for cols in groups]
    idx = [[header.index(c) for c in cols] if ok else None for cols, ok in zip(groups, present)]
    out = [{} for _ in groups]
    for line in lines[1:]:
        vals = line.split(",")
        if len(vals) != len(header):
            continue          # a last line cut short
        try:
            row = [float(v) for v in vals]
        except ValueError:
            continue
        t = int(row[0])
        for d, ix in zip(out, idx):
            if ix is not None:
                d[t] = tuple(row[i] for i in ix)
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


def summarize(plan, run_dir: pathlib.Path, files, out, t_launch: float,
              t_end: float) -> tuple[dict, list, tuple]:
    """The summary of a finished run, and for the figures the flight record's rows and truth.csv's drag and
    eq. (50) columns (time_usec -> values; truth.csv read once)."""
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
    pose, drag, attitude = read_truth_groups(run_dir / files.truth, POSE_COLUMNS, DRAG_COLUMNS,
                                             ATTITUDE_DISTURBANCE_COLUMNS)
    truth = truth_metrics(rows, pose, T)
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
        "processes": {"vehicle": {"pid": out.vehicle_pid, "exit": out.vehicle_exit, "argv": out.vehicle_argv,
                                  "started": out.started},
                      "companion": {"pid": out.companion_pid, "exit": crc, "argv": out.companion_argv,
                                    "started": out.started}},
        "companion": {k: comp[k] for k in ("latency_us", "states_received", "setpoints_sent", "saturated_steps",
                                           "thrust_clamped", "rejected_inbound", "foreign_datagrams", "signed", "modes",
                                           "vehicle")
                      if comp and k in comp},
        "files": {k: v for k, v in files.as_dict().items() if (run_dir / v).exists() or k == "summary"},
        "run_dir": str(run_dir),
    }
    return summary, rows, (drag, attitude)


# --------------------------------------------------------------------------- figures
#
# Every time panel: robust or data-set y-limits of at least a minimum span (round-off never looks like
# oscillation), the mission's segments as vertical lines named on the top panel, the periods the command
# was limited shaded; legends and notes to the right of the data.

SPAN_POSITION = 0.1      # m: the least y-range of a position panel
SPAN_ANGLE = 0.05        # rad: of an angle panel
SPAN_U1 = 0.5            # m/s^2: of the U1 panel
SPAN_THRUST = 0.02       # normalized thrust
SPAN_TRACK = 0.2         # m: of each axis of the track
WIRE_CLAMP_TOL = 1e-4    # normalized thrust the wire range must take off the command to count as clamped
ROBUST_PCT = (0.5, 99.5)  # the percentiles that set a command panel's limits
_LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8, "borderaxespad": 0.0}
_NOTE = {"fontsize": 7, "va": "bottom", "ha": "left"}
_LOOP_LIMITED = "C1"     # shading: the position loop limited (thrust range, tilt cone)
_WIRE_CLAMPED = "C3"     # shading: the sent thrust clamped to the wire range


def _finite(arrays):
    import numpy as np
    v = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in arrays]) if arrays else np.zeros(0)
    return v[np.isfinite(v)]


def min_span(lo: float, hi: float, span: float) -> tuple[float, float]:
    """(lo, hi) widened about its centre to at least ``span``."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return -span / 2, span / 2
    if hi - lo >= span:
        return lo, hi
    c = 0.5 * (lo + hi)
    return c - span / 2, c + span / 2


def data_limits(arrays, span: float, margin: float = 0.05) -> tuple[float, float]:
    """y-limits holding every finite value (with a margin), at least ``span`` wide, centred on the data."""
    v = _finite(arrays)
    if not v.size:
        return -span / 2, span / 2
    lo, hi = float(v.min()), float(v.max())
    pad = margin * (hi - lo)
    return min_span(lo - pad, hi + pad, span)


def robust_limits(arrays, span: float, pct=ROBUST_PCT, margin: float = 0.05,
                  reach: float = 1.0) -> tuple[float, float]:
    """y-limits a few spikes do not set: the ``pct`` percentiles of the finite values, out to the true
    extreme where it lies within ``reach`` times that range beyond them, with a margin; at least ``span``
    wide, centred on the data.  What lies beyond is for :func:`mark_clipped`."""
    import numpy as np
    v = _finite(arrays)
    if not v.size:
        return -span / 2, span / 2
    p_lo, p_hi = (float(p) for p in np.percentile(v, pct))
    width = max(p_hi - p_lo, span)
    v_lo, v_hi = float(v.min()), float(v.max())
    lo = v_lo if v_lo >= p_lo - reach * width else p_lo
    hi = v_hi if v_hi <= p_hi + reach * width else p_hi
    pad = margin * max(hi - lo, span)
    return min_span(lo - pad, hi + pad, span)


def mark_clipped(ax, t, y, lo: float, hi: float, color="C3") -> list[str]:
    """Samples of ``y`` beyond (lo, hi) drawn as triangles on the axis edge; the notes of their count and
    extreme (for :func:`robust_axis`)."""
    import numpy as np
    y = np.asarray(y, dtype=float)
    notes = []
    for mask, edge, mk, word, ext in ((y > hi, hi, "^", "above", np.max), (y < lo, lo, "v", "below", np.min)):
        n = int(mask.sum())
        if not n:
            continue
        ax.plot(np.asarray(t)[mask], np.full(n, edge), mk, color=color, ms=5, clip_on=False, zorder=5,
                gid="clipped", label="beyond the axis")
        notes.append(f"{n} {word}, {'max' if word == 'above' else 'min'} {ext(y[mask]):.3g}")
    return notes


def robust_axis(ax, t, series, span: float, unit: str) -> tuple[float, float]:
    """Robust y-limits for the (values, label) ``series`` of a command panel; spikes marked, not scaled to."""
    lo, hi = robust_limits([y for y, _ in series], span)
    ax.set_ylim(lo, hi)
    notes = []
    for y, label in series:
        notes += [f"{label}: {n}" for n in mark_clipped(ax, t, y, lo, hi)]
    if notes:
        ax.text(1.01, 0.0, "beyond the axis (" + unit + "):\n" + "\n".join(notes), transform=ax.transAxes,
                gid="clipped-note", **_NOTE)
    return lo, hi


def runs(mask, gap: int = 0) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` holds; gaps of at most ``gap`` samples are bridged."""
    import numpy as np
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    d = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out = [[int(starts[0]), int(stops[0])]]
    for a, b in zip(starts[1:], stops[1:]):
        if a - out[-1][1] <= gap:
            out[-1][1] = int(b)
        else:
            out.append([int(a), int(b)])
    return [(a, b) for a, b in out]


def shade(ax, t, mask, color: str, label: str, gid: str) -> list:
    """The periods where ``mask`` holds as full-height bands (each sample covers one period); gaps
    narrower than a thousandth of the flight (below a pixel) are bridged."""
    import numpy as np
    from matplotlib.patches import Rectangle
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return []
    dt = float(np.median(np.diff(t)))
    patches = []
    for a, b in runs(mask, gap=max(0, t.size // 1000)):
        r = Rectangle((t[a], 0.0), t[b - 1] + dt - t[a], 1.0, transform=ax.get_xaxis_transform(), color=color,
                      alpha=0.18, lw=0, zorder=0, gid=gid, label=label if not patches else "_nolegend_")
        ax.add_patch(r)
        patches.append(r)
    return patches


def segment_starts(t, seg, mission) -> list[tuple[float, str]]:
    """(mission time, name) where each segment of the record begins, from its ``segment`` column."""
    import numpy as np

    from companion.mission import segment_type
    seg = np.asarray(seg).astype(int)
    if not seg.size:
        return []
    first = np.concatenate(([0], np.flatnonzero(np.diff(seg)) + 1))
    segs = mission.segments
    return [(float(t[k]), f"{seg[k] + 1} {segment_type(segs[seg[k]])}" if 0 <= seg[k] < len(segs) else "done")
            for k in first]


def mark_segments(axes, starts, t_span: tuple[float, float]) -> None:
    """Each segment's start as a vertical line on every panel, its name above the top panel (names that
    would overlap the one before go a row higher); ``t_span`` is the time axis' data range."""
    for ax in axes:
        for t0, _ in starts:
            ax.axvline(t0, color="0.45", lw=0.8, ls=":", zorder=1, gid="segment")
    top = axes[0]
    width = max(t_span[1] - t_span[0], 1e-9)
    row_end: list[float] = []          # per row of names: where its last name ends (fraction of the axis)
    for t0, name in starts:
        x = (t0 - t_span[0]) / width
        row = next((k for k, end in enumerate(row_end) if x >= end), len(row_end))
        if row == len(row_end):
            row_end.append(0.0)
        row_end[row] = x + 0.0095 * (len(name) + 1)     # 7 pt characters on a ~7 in axis
        top.text(t0, 1.02 + 0.09 * row, name, transform=top.get_xaxis_transform(), fontsize=7, color="0.3",
                 ha="left", va="bottom", clip_on=False, gid="segment-label")


def _thrust_scale(U1, thrust, wire) -> float | None:
    """Normalized thrust per m/s^2 of U1 (MPC_THR_HOVER / g), from the periods the wire range did not clamp."""
    import numpy as np
    lo, hi = wire
    ok = np.isfinite(U1) & np.isfinite(thrust) & (np.abs(U1) > 1e-9) & (thrust > lo + 1e-6) & (thrust < hi - 1e-6)
    if not ok.any():
        return None
    return float(np.median(thrust[ok] / U1[ok]))


def _limited(c, mission):
    """The record's limited periods: the position loop's (``saturated``: thrust range or tilt cone, the
    ESOs fed the limited input) and the wire's (the sent thrust clamped to the wire range), the commanded
    normalized thrust (U1 MPC_THR_HOVER / g, None when no period shows the scale) and the wire range."""
    import numpy as np
    lim = mission.limits
    wire = (-1.0, 1.0) if lim is None else tuple(lim.thrust)
    scale = _thrust_scale(c["U1"], c["thrust"], wire)
    if scale is not None:
        commanded = c["U1"] * scale
        clamped = np.abs(commanded - c["thrust"]) > WIRE_CLAMP_TOL
    else:
        commanded = None
        clamped = (c["thrust"] <= wire[0] + 1e-9) | (c["thrust"] >= wire[1] - 1e-9)
    return c["saturated"] > 0.5, clamped, commanded, wire


def _share(mask) -> str:
    f = float(mask.mean()) if mask.size else 0.0
    return f"{f:.0%}" if f >= 0.1 else f"{f:.1%}"


def _shade_limited(axes, t, loop, wire) -> None:
    """Both kinds of limited period on every panel; the legend entries on the top one."""
    for k, ax in enumerate(axes):
        if loop.any():
            shade(ax, t, loop, _LOOP_LIMITED, f"position loop limited ({_share(loop)} of periods)" if k == 0
                  else "_nolegend_", "saturated")
        if wire.any():
            shade(ax, t, wire, _WIRE_CLAMPED, f"thrust clamped to the wire range ({_share(wire)})" if k == 0
                  else "_nolegend_", "clamped")


def _panel(ax, ylabel: str) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.ticklabel_format(axis="y", useOffset=False)


def build_figures(rows, plan) -> dict:
    """position.png, commands.png and track.png of a flight record as matplotlib Figures (not yet saved);
    raises :class:`companion.plots.PlotsUnavailable` without matplotlib."""
    import numpy as np

    from companion.plots import pyplot
    plt = pyplot()
    a = np.asarray(rows, dtype=float).reshape(-1, len(ROW_NAMES))
    c = {n: a[:, i] for i, n in enumerate(ROW_NAMES)}
    t = c["t"]
    mission = plan.mission
    name = mission.name
    starts = segment_starts(t, c["segment"], mission)
    t_span = (float(t[0]), float(t[-1])) if t.size else (0.0, 1.0)
    loop, wire, commanded, wire_range = _limited(c, mission)
    iae = flight_metrics(rows, plan.control.T)["iae"] if len(rows) else {}
    figs = {}

    # Position: reference (dashed) and flown, per axis.
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for ax, axis in zip(axes, AXES):
        unit = "rad" if axis == "psi" else "m"
        ref, y = c[f"ref_{axis}"], c[axis]
        ax.plot(t, ref, "k--", lw=1.2, label="reference")
        ax.plot(t, y, lw=1.0, color="C0", label=LABELS.get(plan.controller, plan.controller))
        _panel(ax, f"{axis} ({unit})")
        ax.set_ylim(*data_limits([ref, y], SPAN_ANGLE if axis == "psi" else SPAN_POSITION))
        if axis in iae:
            ax.text(1.01, 0.0, f"IAE {iae[axis]:.4g} {unit}\u00b7s\n(companion's estimate)", transform=ax.transAxes,
                    gid="iae-note", **_NOTE)
    _shade_limited(axes, t, loop, wire)
    mark_segments(axes, starts, t_span)
    axes[0].legend(**_LEGEND)
    axes[-1].set_xlabel("mission time (s)")
    fig.suptitle(f"{name}: reference and flown position (paper frame: x North, y West, z Up)")
    figs["position.png"] = fig

    # Commands: U1, normalized thrust (commanded and applied), and each angle desired (dashed) and flown.
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    ax = axes[0]
    ax.plot(t, c["U1"], lw=1.0, color="C0", label="U1 (position loop)")
    _panel(ax, "U1 (m/s\u00b2)")
    robust_axis(ax, t, [(c["U1"], "U1")], SPAN_U1, "m/s\u00b2")
    ax = axes[1]
    series = [(c["thrust"], "applied")]
    if commanded is not None:      # on top: where the two part, the wire range clamped the command
        ax.plot(t, commanded, "--", lw=0.9, color="k", zorder=3, label="commanded (U1 hover / g)")
        series.append((commanded, "commanded"))
    ax.plot(t, c["thrust"], lw=1.6, color="C0", label="applied (sent)")
    _panel(ax, "thrust (normalized)")
    lo, hi = robust_axis(ax, t, series, SPAN_THRUST, "normalized")
    shown = [edge for edge in wire_range if lo <= edge <= hi]       # the range's edges within view
    for k, edge in enumerate(shown):
        ax.axhline(edge, color="C3", lw=0.8, ls="-.", gid="thrust-range",
                   label="wire range (limits)" if k == 0 else "_nolegend_")
    tilt = mission.limits.tilt_max if mission.limits is not None else None
    for ax, angle in zip(axes[2:], ("phi", "theta", "psi")):
        # The flown angle over the wider dashed set-point: both show where they agree, and a noisy set-point
        # does not hide the attitude.
        ax.plot(t, c[f"{angle}_d"], "--", lw=1.3, color="k", label=f"{angle}_d (desired)")
        ax.plot(t, c[angle], lw=1.0, color="C0", alpha=0.9, zorder=2.5, label=f"{angle} (flown)")
        _panel(ax, f"{angle} (rad)")
        lo, hi = robust_axis(ax, t, [(c[f"{angle}_d"], f"{angle}_d"), (c[angle], angle)], SPAN_ANGLE, "rad")
        if tilt is not None and angle != "psi":       # one angle alone may reach the tilt cone's edge
            for k, edge in enumerate(e for e in (-tilt, tilt) if lo <= e <= hi):
                ax.axhline(edge, color="C3", lw=0.8, ls="-.", gid="tilt-limit",
                           label="tilt limit" if k == 0 else "_nolegend_")
    _shade_limited(axes, t, loop, wire)
    mark_segments(axes, starts, t_span)
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        keep = {}
        for h, lab in zip(handles, labels):
            keep.setdefault(lab, h)
        ax.legend(list(keep.values()), list(keep.keys()), **_LEGEND)
    axes[-1].set_xlabel("mission time (s)")
    fig.suptitle(f"{name}: commands sent (SET_ATTITUDE_TARGET) and the attitude flown")
    figs["commands.png"] = fig

    # Track from above: North up, East right; start, end and the direction of travel.
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot()
    ax.plot(c["ref_y"], c["ref_x"], "k--", lw=1.2, label="reference")
    ax.plot(c["y"], c["x"], lw=1.0, color="C0", label="flown")
    _track_arrows(ax, c["y"], c["x"])
    if t.size:
        ax.plot(c["y"][0], c["x"][0], "o", color="C2", ms=8, zorder=5, gid="start", label="start")
        ax.plot(c["y"][-1], c["x"][-1], "s", color="C3", ms=7, zorder=5, gid="end", label="end")
    ylo, yhi = data_limits([c["ref_y"], c["y"]], SPAN_TRACK)
    xlo, xhi = data_limits([c["ref_x"], c["x"]], SPAN_TRACK)
    span = max(yhi - ylo, xhi - xlo)                  # one scale on both axes (equal aspect)
    ylo, yhi = min_span(ylo, yhi, span)
    xlo, xhi = min_span(xlo, xhi, span)
    ax.set_xlim(yhi, ylo)          # y West to the left: East is right, as on a map
    ax.set_ylim(xlo, xhi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("y (m, West)")
    ax.set_ylabel("x (m, North)")
    ax.grid(True, alpha=0.3)
    ax.legend(**_LEGEND)
    fig.suptitle(f"{name}: track seen from above")
    figs["track.png"] = fig
    return figs


def _track_arrows(ax, y, x, n: int = 5) -> None:
    """``n`` arrows along the flown track, evenly spaced by distance, pointing the way it was flown."""
    import numpy as np
    p = np.column_stack([y, x])
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 2:
        return
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))))
    total = s[-1]
    if total < 1e-3:
        return
    for f in (np.arange(n) + 0.5) / n:
        k = int(np.searchsorted(s, f * total))
        j = int(np.searchsorted(s, s[k] + 0.02 * total))
        k, j = min(k, len(p) - 2), min(max(j, k + 1), len(p) - 1)
        ax.annotate("", xy=tuple(p[j]), xytext=tuple(p[k]), gid="direction",
                    arrowprops={"arrowstyle": "-|>", "color": "C0", "lw": 1.2, "mutation_scale": 14})


def vehicle_mass(vehicle_cfg) -> float:
    """The nominal mass, kg, of a vehicle configuration: its airframe's, else eq. (1)'s (conditions.vehicle)."""
    from companion.airframe import load_airframe
    prof = vehicle_cfg.profile
    return load_airframe(prof.airframe).mass if prof.airframe is not None else vehicle_cfg.conditions.vehicle.m


def disturbance_series(rows, drag: dict, mass: float):
    """(t, applied drag (K, 3) N, the ESOs' estimate m z3 (K, 3) N, the external-force observer's m ext (K, 3) N)
    of the records matched by time stamp, paper frame (NaN where there is none: PID has no ESO, the external
    observer may be off); None when nothing matches or neither estimate exists."""
    import numpy as np
    if not rows or not drag:
        return None
    c = {n: i for i, n in enumerate(ROW_NAMES)}
    matched = [(r, drag[int(r[c["time_usec"]])]) for r in rows if int(r[c["time_usec"]]) in drag]
    if not matched:
        return None
    t = np.array([r[c["t"]] for r, _ in matched])
    est, ext = (mass * np.array([[r[c[f"{name}_{a}"]] for a in "xyz"] for r, _ in matched]) for name in ("z3", "ext"))
    if not (np.isfinite(est).any() or np.isfinite(ext).any()):
        return None
    return t, np.array([d for _, d in matched]), est, ext


def _rho(a, b) -> float:
    import numpy as np
    ok = np.isfinite(b)
    return float(np.corrcoef(a[ok], b[ok])[0, 1]) if ok.sum() > 2 and a[ok].std() > 0 and b[ok].std() > 0 \
        else float("nan")


def disturbance_figure(series, plan):
    """disturbance.png: the drag force the air put on the vehicle against the position ESOs' estimate m z3 and
    the external-force observer's (N), per horizontal axis, with their correlations."""
    from companion.plots import pyplot
    plt = pyplot()
    t, applied, est, ext = series
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, "xy")):
        ax.plot(t, applied[:, k], lw=1.0, color="k", label="applied drag force (vehicle)")
        ax.plot(t, est[:, k], lw=1.0, color="C0", label="loop's ESO estimate m z3 (companion)")
        ax.plot(t, ext[:, k], lw=0.8, color="C3", label="external-force observer (companion)")
        _panel(ax, f"F_{axis} (N)")
        ax.text(1.01, 0.0, f"Pearson rho {_rho(applied[:, k], est[:, k]):.3f} (ESO), "
                f"{_rho(applied[:, k], ext[:, k]):.3f} (external)", transform=ax.transAxes, gid="rho-note", **_NOTE)
    axes[0].legend(**_LEGEND)
    axes[-1].set_xlabel("mission time (s)")
    fig.suptitle(f"{plan.mission.name}: the wind's force and the companion's estimates of it (paper frame)")
    return fig


def attitude_disturbance_series(truth: dict, rows):
    """(t s of the mission, eq. (50)'s disturbance (K, 3) rad/s^2, the vehicle's attitude ESOs' z3 (K, 3) rad/s^2)
    from truth.csv's ``truth`` (time_usec -> (dist_phi, dist_theta, dist_psi, z3_phi, z3_theta, z3_psi)), every
    period within the flight record ``rows`` (the mission, not what the vehicle flew after it); None when nothing
    matches or the vehicle has no attitude observer."""
    import numpy as np
    if not rows or not truth:
        return None
    col = ROW_NAMES.index("time_usec")
    first, last = int(rows[0][col]), int(rows[-1][col])
    stamps = sorted(t for t in truth if first <= t <= last)
    if not stamps:
        return None
    both = np.array([truth[t] for t in stamps], dtype=float)
    if not np.isfinite(both[:, 3:]).any():
        return None
    return np.array([(t - first) * 1e-6 for t in stamps]), both[:, :3], both[:, 3:]


SETTLED_S = 1.0      # s into the mission (just after arming) the observers are taken to have converged


def attitude_disturbance_figure(series, plan):
    """attitude-disturbance.png: eq. (50)'s disturbance the vehicle applied against its attitude ESOs' estimate
    z3 (rad/s^2), roll, pitch and yaw, with their correlation from :data:`SETTLED_S` on (the observers' start,
    hundreds of rad/s^2 in the first tenths of a second, is drawn but not counted, and the axis is scaled to the
    rest)."""
    import numpy as np

    from companion.plots import pyplot
    plt = pyplot()
    t, applied, est = series
    settled = t >= SETTLED_S
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("phi", "theta", "psi"))):
        ax.plot(t, applied[:, k], lw=1.0, color="k", label="eq. (50) disturbance (vehicle)")
        ax.plot(t, est[:, k], lw=0.8, color="C0", label="attitude ESO estimate z3 (vehicle)")
        _panel(ax, f"d_{name} (rad/s^2)")
        if settled.sum() > 2:
            seen = np.concatenate([applied[settled, k], est[settled, k]])
            lo, hi = float(np.nanmin(seen)), float(np.nanmax(seen))
            pad = 0.1 * (hi - lo) or 1.0
            ax.set_ylim(lo - pad, hi + pad)
        ax.text(1.01, 0.0, f"Pearson rho {_rho(applied[settled, k], est[settled, k]):.3f} (from {SETTLED_S:g} s)",
                transform=ax.transAxes, gid="rho-note", **_NOTE)
    axes[0].legend(**_LEGEND)
    axes[-1].set_xlabel("mission time (s)")
    fig.suptitle(f"{plan.mission.name}: eq. (50)'s disturbance and the attitude loop's estimate of it")
    return fig


def plots(rows, run_dir: pathlib.Path, plan, err, truth: tuple = ({}, {})) -> list[str]:
    """position.png, commands.png and track.png of a flight record, disturbance.png where the air put a force on
    the vehicle and attitude-disturbance.png where eq. (50) acted on it and the vehicle observes it (``truth``:
    truth.csv's drag and eq. (50) columns, as :func:`summarize` read them); [] (and a note) without matplotlib."""
    from companion.plots import PlotsUnavailable, save_figure
    drag, torque = truth
    try:
        figs = build_figures(rows, plan)
        if any(any(v) for v in drag.values()):
            series = disturbance_series(rows, drag, vehicle_mass(plan.vehicle))
            if series is not None:
                figs["disturbance.png"] = disturbance_figure(series, plan)
        if any(any(v[:3]) for v in torque.values()):
            series = attitude_disturbance_series(torque, rows)
            if series is not None:
                figs["attitude-disturbance.png"] = attitude_disturbance_figure(series, plan)
    except PlotsUnavailable as exc:
        print(f"launch: {exc}", file=err)
        return []
    return [save_figure(fig, run_dir / name).name for name, fig in figs.items()]


def format_table(summary: dict) -> str:
    """The results table: IAE per axis (and the paper's, where there is one), peak error, time in offboard.

    IAE (eq. (49), the integral of |e| dt) is in m·s for x, y, z and rad·s for psi; the peak error in m and rad.
    """
    iae = summary.get("iae") or {}
    peak = summary.get("peak_error") or {}
    paper = summary.get("paper_iae")
    head = f"{'axis':5s} {'IAE':>9s} {'':5s}"           # each figure is followed by its unit
    if paper:
        head += f" {'paper':>9s} {'':5s} {'rel.err':>8s}"
    head += f" {'peak |e|':>9s}"
    title = (f"mission {summary['mission']} ({summary['controller']}, {summary['profile']}, "
             f"{'lockstep' if summary['lockstep'] else 'real time'}): "
             f"{'completed' if summary['completed'] else 'NOT completed'} - {summary['outcome']}")
    lines = [title, head]

    def num(d, a):   # a missing or null figure (no flight) shows as nan
        v = d.get(a)
        return math.nan if v is None else v

    for a in AXES:
        unit = "rad" if a == "psi" else "m"
        v = num(iae, a)
        row = f"{a:5s} {v:9.4f} {unit + '·s':<5s}"
        if paper:
            pv = num(paper, a)
            rel = (v - pv) / pv if pv else math.nan
            row += f" {pv:9.4f} {unit + '·s':<5s} {rel:+8.1%}"
        row += f" {num(peak, a):9.4f} {unit:<3s}"
        lines.append(row.rstrip())
    t = summary.get("timing", {})
    lines.append(f"time in offboard {summary.get('time_in_offboard', 0.0):.2f} s; "
                 f"start-up {_s(t.get('startup_s'))}, flight {_s(t.get('flight_wall_s'))} wall")
    lines.append(f"run folder: {summary['run_dir']}")
    return "\n".join(lines)


def _s(v) -> str:
    return "-" if v is None else f"{v:.2f} s"
