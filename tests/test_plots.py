"""The launch figures (position.png, commands.png, track.png) read back from their matplotlib Figures.

A synthetic flight record (no flight): a take-off then a hold, a 7e5 m/s^2 U1 spike, no yaw (psi at
round-off level), stretches where the position loop was limited, one period the wire range clamped.
"""
from __future__ import annotations

import types

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from companion.mission import build_mission, load_mission
from companion.offboard import ROW_NAMES
from sim_bridge.launch.report import (
    SPAN_ANGLE,
    SPAN_POSITION,
    SPAN_TRACK,
    build_figures,
    data_limits,
    format_table,
    min_span,
    plots,
    robust_limits,
    runs,
)

T = 0.01
N = 2000                      # 20 s
G, HOVER = 9.8, 0.5
SPIKE_AT, SPIKE = 500, 7.0e5
SATURATED = ((3.0, 5.0), (12.0, 13.0))      # s: where the position loop limited the command
SEGMENT_START = 8.0                         # s: the hold begins


def _mission(limits=True):
    data = {"name": "synthetic", "segments": [{"type": "takeoff", "altitude": 2.0}, {"type": "hold", "duration": 10.0}]}
    data["limits"] = {"thrust": [0.0, 0.8], "tilt_max": 0.2} if limits else None
    return build_mission(data, "test")


def _plan(mission=None):
    return types.SimpleNamespace(mission=mission or _mission(), controller="adrc-gpc",
                                 control=types.SimpleNamespace(T=T))


def _record(n=N):
    rng = np.random.default_rng(1)
    t = np.arange(n) * T
    c = {name: np.zeros(n) for name in ROW_NAMES}
    c["t"] = t
    c["time_usec"] = np.round(t * 1e6)
    c["segment"] = (t >= SEGMENT_START).astype(float)
    c["ref_x"] = np.minimum(t / 10.0, 1.0)
    c["x"] = np.minimum(np.maximum(t - 0.5, 0.0) / 10.0, 1.0)
    c["ref_z"] = np.minimum(t, 2.0)
    c["z"] = np.minimum(np.maximum(t - 0.3, 0.0), 2.0)
    c["psi"] = 1e-8 * rng.standard_normal(n)            # no yaw: round-off only
    c["psi_d"] = 1e-9 * rng.standard_normal(n)
    c["phi_d"] = 0.1 * np.sin(t)
    c["phi"] = 0.1 * np.sin(t - 0.1)
    c["theta_d"] = 0.05 * np.cos(0.5 * t)
    c["theta"] = 0.05 * np.cos(0.5 * t - 0.1)
    c["U1"] = G + 0.5 * np.sin(2 * t)
    if n > SPIKE_AT:
        c["U1"][SPIKE_AT] = SPIKE
    c["thrust"] = np.clip(c["U1"] * HOVER / G, 0.0, 0.8)
    for a, b in SATURATED:
        c["saturated"][(t >= a) & (t < b)] = 1.0
    return [tuple(float(c[name][k]) for name in ROW_NAMES) for k in range(n)]


@pytest.fixture(scope="module")
def figs():
    import matplotlib.pyplot as plt
    out = build_figures(_record(), _plan())
    yield out
    for fig in out.values():
        plt.close(fig)


def _axis(fig, ylabel):
    (ax,) = [a for a in fig.axes if a.get_ylabel() == ylabel]
    return ax


def _lines(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


def _line(ax, label):
    (ln,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return ln


def test_the_three_figures(figs):
    assert set(figs) == {"position.png", "commands.png", "track.png"}


def test_u1_limits_exclude_the_spike_and_mark_it(figs):
    ax = _axis(figs["commands.png"], "U1 (m/s²)")
    lo, hi = ax.get_ylim()
    assert hi < 20.0 and lo > 0.0                      # set by the flight, not by the 7e5 spike
    assert lo < G - 0.5 and hi > G + 0.5               # the whole of the real signal is in view
    (marks,) = _lines(ax, "clipped")
    assert list(marks.get_xdata()) == pytest.approx([SPIKE_AT * T])
    assert list(marks.get_ydata()) == pytest.approx([hi])          # on the axis edge
    (note,) = [tx for tx in ax.texts if tx.get_gid() == "clipped-note"]
    assert "1 above" in note.get_text() and "max 7e+05" in note.get_text()


def test_robust_limits():
    v = np.r_[np.sin(np.linspace(0, 20, 2000)), 1e6, -500.0]
    lo, hi = robust_limits([v], 0.1)
    assert -1.2 < lo < -0.99 and 0.99 < hi < 1.2
    # A real transient within reach of the body of the signal stays in view.
    w = np.r_[np.zeros(1990), np.full(10, 1.5), np.linspace(-1, 1, 1000)]
    assert robust_limits([w], 0.1)[1] >= 1.5
    assert robust_limits([np.full(10, 3.0)], 0.5) == pytest.approx((2.75, 3.25))
    assert robust_limits([np.array([np.nan, np.inf])], 0.2) == pytest.approx((-0.1, 0.1))


def test_min_span_is_centred():
    assert min_span(1.0, 1.0 + 1e-8, 0.1) == pytest.approx((0.95, 1.05))
    assert min_span(0.0, 2.0, 0.1) == (0.0, 2.0)
    lo, hi = data_limits([np.full(5, 2.0), np.full(5, 2.0 + 1e-9)], SPAN_POSITION)
    assert hi - lo == pytest.approx(SPAN_POSITION) and (lo + hi) / 2 == pytest.approx(2.0)


def test_one_panel_per_angle_desired_and_flown(figs):
    rec = np.asarray(_record())
    for angle in ("phi", "theta", "psi"):
        ax = _axis(figs["commands.png"], f"{angle} (rad)")
        desired, flown = _line(ax, f"{angle}_d (desired)"), _line(ax, f"{angle} (flown)")
        assert desired.get_linestyle() == "--" and flown.get_linestyle() == "-"
        assert np.allclose(desired.get_ydata(), rec[:, ROW_NAMES.index(f"{angle}_d")])
        assert np.allclose(flown.get_ydata(), rec[:, ROW_NAMES.index(angle)])
        leg = ax.get_legend()
        assert leg is not None and leg.get_bbox_to_anchor().x0 > ax.get_window_extent().x1 - 1   # beside the data


def test_yaw_free_flight_keeps_the_minimum_span(figs):
    for name, ylabel in (("position.png", "psi (rad)"), ("commands.png", "psi (rad)")):
        lo, hi = _axis(figs[name], ylabel).get_ylim()
        assert hi - lo >= SPAN_ANGLE * (1 - 1e-9)
        assert abs((lo + hi) / 2) < 1e-6                   # centred on the data
    for axis in ("x (m)", "y (m)", "z (m)"):
        lo, hi = _axis(figs["position.png"], axis).get_ylim()
        assert hi - lo >= SPAN_POSITION * (1 - 1e-9)


def test_saturation_is_shaded_where_the_loop_was_limited(figs):
    for ax in figs["commands.png"].axes + figs["position.png"].axes:
        spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches if p.get_gid() == "saturated")
        assert len(spans) == len(SATURATED)
        for (a, b), (x0, x1) in zip(SATURATED, spans):
            assert x0 == pytest.approx(a, abs=T / 2) and x1 == pytest.approx(b, abs=T / 2)
        (clamp,) = [p for p in ax.patches if p.get_gid() == "clamped"]      # the spike's period
        assert clamp.get_x() == pytest.approx(SPIKE_AT * T)
    top = figs["commands.png"].axes[0]
    labels = [tx.get_text() for tx in top.get_legend().get_texts()]
    assert any(lab.startswith("position loop limited (15%") for lab in labels)
    assert any(lab.startswith("thrust clamped to the wire range") for lab in labels)


def test_applied_and_commanded_thrust(figs):
    ax = _axis(figs["commands.png"], "thrust (normalized)")
    rec = np.asarray(_record())
    applied, commanded = _line(ax, "applied (sent)"), _line(ax, "commanded (U1 hover / g)")
    assert np.allclose(applied.get_ydata(), rec[:, ROW_NAMES.index("thrust")])
    assert np.allclose(commanded.get_ydata(), rec[:, ROW_NAMES.index("U1")] * HOVER / G)
    assert ax.get_ylim()[1] < 0.8                      # the commanded spike (3.6e4) is marked, not scaled to
    # Both beyond the axis at the spike: the command, and the applied thrust the wire range held at 0.8.
    assert [ln.get_xdata()[0] for ln in _lines(ax, "clipped")] == pytest.approx([SPIKE_AT * T] * 2)
    (note,) = [tx for tx in ax.texts if tx.get_gid() == "clipped-note"]
    assert "applied: 1 above, max 0.8" in note.get_text() and "commanded: 1 above, max 3.57e+04" in note.get_text()


def test_segment_lines_and_names_on_every_time_plot(figs):
    for name in ("position.png", "commands.png"):
        fig = figs[name]
        for ax in fig.axes:
            xs = sorted(ln.get_xdata()[0] for ln in _lines(ax, "segment"))
            assert xs == pytest.approx([0.0, SEGMENT_START])
        texts = {tx.get_text(): tx.get_position()[0] for tx in fig.axes[0].texts if tx.get_gid() == "segment-label"}
        assert texts == pytest.approx({"1 takeoff": 0.0, "2 hold": SEGMENT_START})


def test_axis_labels_carry_units(figs):
    units = ("(m)", "(rad)", "(m/s²)", "(normalized)", "(s)", "(m, North)", "(m, West)")
    for fig in figs.values():
        for ax in fig.axes:
            assert ax.get_ylabel().endswith(units), ax.get_ylabel()
            assert ax.get_xlabel() == "" or ax.get_xlabel().endswith(units), ax.get_xlabel()
    for name in ("position.png", "commands.png"):
        assert figs[name].axes[-1].get_xlabel() == "mission time (s)"
    notes = [tx.get_text() for ax in figs["position.png"].axes for tx in ax.texts if tx.get_gid() == "iae-note"]
    assert len(notes) == 4 and all("m·s" in n for n in notes[:3]) and "rad·s" in notes[3]


def test_track_start_direction_and_equal_aspect(figs):
    (ax,) = figs["track.png"].axes
    rec = np.asarray(_record())
    (start,) = _lines(ax, "start")
    assert (start.get_xdata()[0], start.get_ydata()[0]) == (rec[0, ROW_NAMES.index("y")], rec[0, ROW_NAMES.index("x")])
    assert "start" in [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert len([c for c in ax.texts if c.get_gid() == "direction"]) >= 3
    assert ax.get_aspect() == 1.0
    lo, hi = sorted(ax.get_xlim())
    assert hi - lo >= SPAN_TRACK * (1 - 1e-9)          # y never moves: the minimum span, not round-off
    assert ax.get_xlim()[0] > ax.get_xlim()[1]          # West to the left


def test_unlimited_mission_and_short_record():
    import matplotlib.pyplot as plt
    plan = _plan(load_mission("circle"))               # limits: null, one experiment segment
    rows = _record(3)
    out = build_figures(rows, plan)
    assert [tx.get_text() for tx in out["position.png"].axes[0].texts if tx.get_gid() == "segment-label"] == [
        "1 experiment"]
    for fig in out.values():
        plt.close(fig)


def test_plots_writes_the_pngs(tmp_path):
    import io
    rows = _record(300)
    names = plots(rows, tmp_path, _plan(_mission(limits=False)), io.StringIO())
    assert names == ["position.png", "commands.png", "track.png"]
    for n in names:
        assert (tmp_path / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # With truth.csv's drag and eq. (50) columns (as summarize read them, per time stamp): their two figures too.
    stamps = [int(r[ROW_NAMES.index("time_usec")]) for r in rows]
    drag = {t: (0.1 * np.sin(1e-6 * t), 0.2, 0.0) for t in stamps}
    attitude = {t: (1.0, -1.0, 0.5, 0.9, -1.1, 0.4) for t in stamps}
    from sim_bridge.config import load_vehicle_config
    plan = _plan(_mission(limits=False))
    plan.vehicle = load_vehicle_config("x500")                 # disturbance.png's force: the airframe's mass
    (tmp_path / "truth").mkdir()
    names = plots(rows, tmp_path / "truth", plan, io.StringIO(), (drag, attitude))
    assert names[3:] == ["disturbance.png", "attitude-disturbance.png"]
    assert (tmp_path / "truth" / "disturbance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_bridges_short_gaps():
    m = np.array([0, 1, 1, 0, 1, 0, 0, 0, 1], dtype=bool)
    assert runs(m) == [(1, 3), (4, 5), (8, 9)]
    assert runs(m, gap=1) == [(1, 5), (8, 9)]
    assert runs(np.zeros(4, dtype=bool)) == []


def test_table_gives_iae_units():
    summary = {"mission": "square", "controller": "adrc-gpc", "profile": "realistic", "lockstep": True,
               "completed": True, "outcome": "mission completed", "run_dir": "/tmp/run",
               "iae": {"x": 2.1633, "y": 2.1623, "z": 2.0738, "psi": 0.0515},
               "peak_error": {"x": 0.28, "y": 0.28, "z": 0.48, "psi": 0.0086},
               "paper_iae": {"x": 2.2631, "y": 2.5466, "z": 0.496, "psi": 0.233}}
    rows = {line.split()[0]: line for line in format_table(summary).splitlines()[2:6]}
    for axis in ("x", "y", "z"):
        assert rows[axis].count("m·s") == 2 and rows[axis].rstrip().endswith(" m")     # IAE, paper's; peak
    assert rows["psi"].count("rad·s") == 2 and rows["psi"].rstrip().endswith(" rad")
    assert "2.1633 m·s" in rows["x"] and "0.0515 rad·s" in rows["psi"]
    summary["paper_iae"] = None
    summary["iae"] = None
    table = format_table(summary)
    assert "nan m·s" in table and "nan rad·s" in table
