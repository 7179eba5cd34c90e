"""Tracking a reference known ahead: ADRC's and PID's feed-forward (position.feedforward, companion.control.laws.
Tracking), the rates the position loop derives or takes from the shaper, and the shipped circle-track mission
flown with and without it (and with and without the GPC's preview)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.control.cascade import PositionController, feedforward_rates
from companion.control.eso import design_eso
from companion.control.laws import ADRCController, PIDController, Tracking
from companion.control.params import ControllerParams, PositionLoopParams
from companion.control.shaping import ReferenceShaper
from companion.experiment import load_experiment_spec
from sim_bridge.inprocess import fly_mission
from sim_bridge.robustness import mission_plan

T = 0.005


def _follow(law, ref, n: int = 2000):
    """The law on a ZOH double integrator following ref(k) (a function of the period), given as a plain float or
    as Tracking with its exact rate and acceleration; the last second's mean error."""
    out = {}
    for tracked in (False, True):
        law.reset(0.0)
        x = v = 0.0
        err = []
        for k in range(n):
            r, rd, rdd = ref(k * T)
            u = law.step(Tracking(r, rd, rdd) if tracked else r, x)
            law.applied(u)
            x, v = x + v * T + 0.5 * u * T * T, v + u * T
            err.append(abs(ref((k + 1) * T)[0] - x))
        out[tracked] = float(np.mean(err[-200:]))
    return out


def _sine(t):
    return math.sin(t), math.cos(t), -math.sin(t)


def test_adrc_with_the_reference_rate_and_acceleration_follows_a_sine_that_eq12_lags():
    law = ADRCController(design_eso(10.0, 1.0, T, "zoh-current"), 2.8)
    err = _follow(law, _sine)
    assert err[False] > 0.1 and err[True] < 0.01 * err[False], err


def test_pid_with_the_reference_acceleration_follows_a_sine_better():
    err = _follow(PIDController(6.0, 0.0, 4.0, T), _sine)
    assert err[True] < 0.2 * err[False], err


def test_a_plain_float_reference_is_eq12_as_printed():
    a, b = (ADRCController(design_eso(10.0, 1.0, T, "zoh-current"), 2.8) for _ in range(2))
    for k in range(50):
        assert a.step(1.0, 0.01 * k) == b.step(Tracking(1.0, 0.0, 0.0), 0.01 * k)


def test_feedforward_rates_are_exact_on_a_parabola():
    p = lambda t: 0.3 + 1.5 * t - 2.0 * t * t
    t0 = 0.7
    (v,), (a,) = feedforward_rates((p(t0),), [[p(t0 + T), p(t0 + 2 * T)]], T)
    assert v == pytest.approx(1.5 - 4.0 * t0, abs=1e-9) and a == pytest.approx(-4.0, abs=1e-6)


def test_the_shaper_reports_the_acceleration_it_applied():
    s = ReferenceShaper(2.0, 1.5, T, axes=1)
    s.reset((0.0,))
    v_prev = 0.0
    for _ in range(400):
        s.step((3.0,))
        assert s.a[0] == pytest.approx((s.v[0] - v_prev) / T) and abs(s.a[0]) <= 1.5 + 1e-9
        v_prev = s.v[0]


@pytest.mark.parametrize("kind,horizon", [("adrc", 2), ("pid", 2), ("adrc-gpc", 200)])
def test_the_position_loop_asks_for_what_its_law_uses(kind, horizon):
    loop = PositionLoopParams(controller=kind)
    assert PositionController(loop, T).horizon == horizon
    off = dataclasses.replace(loop, feedforward=False, gpc=dataclasses.replace(loop.gpc, preview=False))
    assert PositionController(off, T).horizon is None


def test_the_papers_experiments_fly_without_feedforward():
    spec = load_experiment_spec("circle")
    params = spec.readings.overrides().apply(ControllerParams())
    assert params.position.feedforward is False and params.position.gpc.preview is False


# ---------------------------------------------------------------------------------------------- the mission
LAWS = ("adrc-gpc", "adrc", "pid")


@pytest.fixture(scope="module")
def circle_track():
    """circle-track (shipped) in process, each law with its tracking (preview / feed-forward) and without:
    {(law, tracking): (completed, {segment type: track_error measured}, failed criteria)}."""
    out = {}
    for law in LAWS:
        plan = mission_plan("circle-track", law, None)
        for tracking in (True, False):
            c = plan.flight.control
            pos = dataclasses.replace(c.position, feedforward=tracking,
                                      gpc=dataclasses.replace(c.position.gpc, preview=tracking))
            f = fly_mission(dataclasses.replace(plan.flight, control=dataclasses.replace(c, position=pos)),
                            plan.vehicle, max_time=plan.flight_time + 30, hover_as_read=True)
            errors = {o["type"]: o["criteria"]["track_error"]["measured"] for o in f.control.outcomes
                      if "track_error" in o["criteria"]}
            out[law, tracking] = (f.completed, errors, f.control.failure())
    return out


def test_every_law_tracking_the_known_path_passes_circle_track(circle_track):
    for law in LAWS:
        completed, errors, failure = circle_track[law, True]
        assert completed, (law, failure)
        assert set(errors) == {"circle", "figure8"}


def test_without_preview_adrc_gpc_fails_circle_track_and_feedforward_cuts_adrc_and_pid_lag_3x(circle_track):
    completed, errors, failure = circle_track["adrc-gpc", False]
    assert not completed and "track_error" in failure, failure
    # Previewed, its last full lap of the circle and of the eight within 0.05 m (a geometric controller's with
    # feed-forward).
    previewed = circle_track["adrc-gpc", True][1]
    assert previewed["circle"] < min(0.05, 0.15 * errors["circle"]) and previewed["figure8"] < 0.05, previewed
    for law in ("adrc", "pid"):
        with_ff, without = circle_track[law, True][1], circle_track[law, False][1]
        for seg in ("circle", "figure8"):
            assert with_ff[seg] < without[seg] / 3.0, (law, seg, with_ff, without)


def test_the_preview_window_holds_a_hold_and_follows_a_path_into_the_next_segment():
    """ReferencePreview: a hold's window is its own value to its last period (the circle after it is not
    previewed); a circle's window past its end is the next segment's reference (the eight it turns into), and the
    ring advanced period by period equals the window sampled afresh."""
    from companion.mission import Pose, Timeline, build_mission
    from companion.offboard.step import ReferencePreview
    m = build_mission({"segments": [
        {"type": "hold", "duration": 1.0},
        {"type": "circle", "center": [-1.0, 0.0, 2.0], "radius": 1.0, "omega": 1.0, "duration": 2.0},
        {"type": "figure8", "center": [0.0, 0.0, 2.0], "radius": 1.0, "omega": 0.5, "duration": 5.0}]})
    tl = Timeline(m, Pose(0.0, 0.0, 2.0, 0.0), airborne=True)
    n, us = 100, 5000
    hold = ReferencePreview(n, us * 1e-6).window(tl, 0, 1_000_000 - us)       # the hold's last period
    assert np.array_equal(hold, np.tile(np.array(tl.within(0, 1.0)[:3])[:, None], (1, n)))
    ring = ReferencePreview(n, us * 1e-6)
    for tau in range(2_500_000, 2_800_000 + us, us):                         # the circle's last half second
        w = ring.window(tl, 1, tau)
    fresh = ReferencePreview(n, us * 1e-6).window(tl, 1, 2_800_000)
    assert np.array_equal(w, fresh)
    for j in range(n):                   # tau + (j + 1) T: the circle up to 3 s, the eight's after
        t = (2_800_000 + (j + 1) * us) * 1e-6
        expect = tl.within(1, t) if t < 3.0 else tl.within(2, t)
        assert tuple(w[:, j]) == pytest.approx(expect[:3], abs=1e-12), j
    assert w[0, -1] != pytest.approx(tl.within(1, 3.0)[0], abs=1e-3)        # not the circle's end held


def test_the_previewed_reference_input_is_bounded_at_a_kink_and_a_smooth_window_is_one_linear_map():
    """The position loop's preview term: sum_i c_i r(k+i) + sum_i f_i u_ff(k+i), u_ff bounded by g per axis.  On a
    circle's window no bound acts and the one linear map of the window gives the same term; a window whose
    reference stops (a kink, an impulse of acceleration) is bounded, so its term is not the linear map's."""
    from companion.control.cascade import ThrustLimits
    from companion.control.gpc import reference_input
    from companion.control.portable import matvec
    pc = PositionController(PositionLoopParams(), T, limits=ThrustLimits(0.0, 19.6, 0.2))
    g = pc.g
    assert pc._ff_lo.ravel().tolist() == [-g, -g, -g] and pc._ff_hi.ravel().tolist() == [g, g, min(19.6 - g, g)]
    n = pc.horizon
    t = np.arange(0, n + 1) * T
    circle = np.array([np.cos(t) - 1.0, np.sin(t), 2.0 + 0.0 * t])
    stop = circle.copy()
    stop[:, 60:] = stop[:, 60:61]

    def term(full, bounded: bool):
        u = reference_input(full, T)
        if bounded:
            u = np.minimum(np.maximum(u, pc._ff_lo), pc._ff_hi)
        return matvec(full, pc.preview_gains) + matvec(u, pc._ff_gains)

    for full, kinked in ((circle, False), (stop, True)):
        got = pc._preview_terms(tuple(full[:, 0]), full[:, 1:])
        assert np.allclose(got, term(full, True), rtol=1e-12, atol=1e-9), (kinked, got)
        assert np.allclose(got, term(full, False), rtol=1e-12, atol=1e-9) != kinked


@pytest.mark.parametrize("Nu", [1, 4])
def test_the_constrained_law_previews_as_the_closed_form_law_where_no_limit_acts(Nu):
    """gpc.constraints: qp with gpc.preview: each move gets its own previewed term (row 0 the closed-form law's),
    so on a circle far inside the limits the position loop commands what the unconstrained previewing loop does
    (to rounding); a tight tilt limit then bounds the same previewing loop's command, which the closed-form law
    clips only after it."""
    from companion.control.cascade import ThrustLimits
    gpc = dataclasses.replace(PositionLoopParams().gpc, N=100, Nu=Nu, lam=1e-3, alpha=0.3)
    free = PositionLoopParams(gpc=gpc)
    qp = PositionLoopParams(gpc=dataclasses.replace(gpc, constraints="qp"))
    wide = ThrustLimits(0.0, 40.0, 1.2)          # its tilt box (the square in the cone) far from the commands
    a, b = PositionController(free, T, limits=wide), PositionController(qp, T, limits=wide)
    assert a.horizon == b.horizon == 100 and b.preview_gains.shape == (Nu, 101)
    assert np.array_equal(b.preview_gains[0], a.preview_gains) and np.array_equal(b._ff_gains[0], a._ff_gains)
    for pc in (a, b):
        pc.reset(0.0, 0.0, 2.0)
    k = np.arange(0, 101)
    for step in range(200):
        t = (step + k) * T
        window = np.array([0.5 * np.sin(t), 0.5 - 0.5 * np.cos(t), 2.0 + 0.0 * t])
        meas = (float(window[0, 0]) + 0.01, float(window[1, 0]), 2.0, 0.0)     # on the path, 1 cm off
        ua = a.step(tuple(window[:, 0]), meas, ahead=window[:, 1:])
        ub = b.step(tuple(window[:, 0]), meas, ahead=window[:, 1:])
        assert ub == pytest.approx(ua, rel=1e-9, abs=1e-9), step
    tight = PositionController(qp, T, limits=ThrustLimits(0.0, 40.0, 0.01))
    tight.reset(0.0, 0.0, 2.0)
    t = k * T
    far = np.array([2.0 + 0.0 * t, 0.0 * t, 2.0 + 0.0 * t])
    U1, phi, theta = tight.step(tuple(far[:, 0]), (0.0, 0.0, 2.0, 0.0), ahead=far[:, 1:])
    assert max(abs(phi), abs(theta)) <= 0.01 + 1e-9 and tight.channels[0].gpc.bound


def test_a_rate_limited_constrained_law_takes_r_k_only():
    gpc = dataclasses.replace(PositionLoopParams().gpc, N=100, Nu=4, constraints="qp", du_max=0.5)
    assert PositionController(PositionLoopParams(gpc=gpc), T).horizon is None
