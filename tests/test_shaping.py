"""Reference shaping: velocity and acceleration limits on the position loop's reference."""
from __future__ import annotations

import numpy as np
import pytest

from companion.control.schema import ConfigError
from companion.control.shaping import ReferenceShaper, VelocityRamp
from companion.mission import build_mission


@pytest.mark.parametrize("target, v_max, a_max", [((1.0, -2.0, 0.3), 1.0, 2.0), ((0.01, 5.0, -0.5), 0.5, 0.25)])
def test_the_shaped_reference_keeps_its_limits_and_lands_on_the_target(target, v_max, a_max):
    T = 0.005
    s = ReferenceShaper(v_max, a_max, T)
    s.reset((0.0, 0.0, 0.0))
    r = np.array([s.step(target) for _ in range(int(60 / T))])
    v = np.diff(np.vstack([[0.0, 0.0, 0.0], r]), axis=0) / T
    a = np.diff(v, axis=0) / T
    assert np.all(np.abs(v) <= v_max + 1e-9) and np.all(np.abs(a) <= a_max * (1 + 1e-6))
    assert tuple(r[-1]) == target                                          # exactly there, and at rest
    for i in range(3):                                                     # never past it
        lo, hi = sorted((0.0, target[i]))
        assert lo - 1e-12 <= r[:, i].min() and r[:, i].max() <= hi + 1e-12
    # The time-optimal profile: a long move reaches v_max and takes about d / v_max + v_max / a_max.
    d = max(abs(t) for t in target)
    arrive = np.argmax(np.all(r == np.array(target), axis=1)) * T
    expect = d / v_max + v_max / a_max if d > v_max ** 2 / a_max else 2 * (d / a_max) ** 0.5
    assert arrive == pytest.approx(expect, rel=0.05, abs=0.05)


def test_a_moving_start_is_brought_to_rest_within_its_limits():
    s = ReferenceShaper(1.0, 1.0, 0.01)
    s.reset((0.0, 0.0, 0.0), velocity=(3.0, 0.0, -0.5))     # faster than allowed: clipped to v_max
    assert s.v == [1.0, 0.0, -0.5]
    r = [s.step((0.0, 0.0, 0.0)) for _ in range(1000)]
    assert r[-1] == (0.0, 0.0, 0.0) and max(p[0] for p in r) == pytest.approx(0.5, abs=0.02)   # v^2 / 2a


def test_a_target_moving_at_its_given_velocity_is_matched_without_chatter():
    """A target at 0.5 m/s given with its velocity (a trajectory or velocity set-point): once caught up the reference
    moves with it, on it, at its velocity and without acceleration.  (The gap was once taken before this period's
    move: the velocity then alternated 0.485 / 0.515 m/s and the acceleration fed forward +-a_max every period.)"""
    T, vt = 0.005, 0.5
    s = ReferenceShaper(100.0, 3.0, T, axes=1)
    s.reset((0.0,))
    rows = []
    for k in range(2000):
        target = vt * (k + 1) * T
        (r,) = s.step((target,), (vt,))
        rows.append((target - r, s.v[0], s.a[0]))
    lag, v, a = np.array(rows[-1000:]).T
    assert np.abs(lag).max() < 1e-9 and np.abs(v - vt).max() < 1e-9 and np.abs(a).max() < 1e-6


def test_a_target_given_with_its_acceleration_is_followed_past_a_max():
    """A circle of 1 m at 1.2 rad/s (1.44 m/s^2 per axis at its peak) against a_max 1: given with its acceleration,
    the reference stays on it (a_max bounds only the correction about the target's own acceleration); given with
    its velocity alone, the shaper cannot keep up with it and falls behind."""
    T, R, W = 0.005, 1.0, 1.2

    def fly(with_accel: bool) -> float:
        s = ReferenceShaper(100.0, 1.0, T, axes=2)
        s.reset((0.0, 0.0), (R * W, 0.0))
        worst = 0.0
        for k in range(1, 3000):
            th = W * k * T
            target = (R * np.sin(th), R * (1.0 - np.cos(th)))
            vel = (R * W * np.cos(th), R * W * np.sin(th))
            acc = (-R * W * W * np.sin(th), R * W * W * np.cos(th))
            r = s.step(target, vel, acc if with_accel else None)
            if k > 1000:
                worst = max(worst, float(np.hypot(r[0] - target[0], r[1] - target[1])))
        return worst
    assert fly(True) < 1e-3
    assert fly(False) > 0.05


@pytest.mark.parametrize("v0, target, a_max, j_max", [((0.0, 0.0, 0.0), (0.5, -2.0, 0.001), 1.0, 1.0),
                                                     ((0.3, -1.0, 0.0), (-2.0, 1.0, 0.0), 3.0, 8.0)])
def test_a_velocity_ramp_keeps_its_acceleration_and_jerk_and_arrives_without_overshoot(v0, target, a_max, j_max):
    T = 0.005
    r = VelocityRamp(T)
    r.reset(v0)
    v = np.array([v0] + [r.step(target, a_max, j_max) for _ in range(int(10 / T))])
    a = np.diff(v, axis=0) / T
    jerk = np.diff(np.vstack([np.zeros(3), a]), axis=0) / T
    assert np.all(np.abs(a) <= a_max * (1 + 1e-9))
    # Within j_max but for the period it arrives, which steps the last of its acceleration to zero (<= 1.2 j_max).
    assert np.all(np.abs(jerk) <= 1.2 * j_max)
    assert np.mean(np.abs(jerk) <= j_max * (1 + 1e-9)) > 0.99
    assert tuple(v[-1]) == target and r.a == [0.0, 0.0, 0.0]                # exactly there, at rest
    for i in range(3):                                                     # never past it
        lo, hi = sorted((v0[i], target[i]))
        assert lo - 1e-12 <= v[:, i].min() and v[:, i].max() <= hi + 1e-12
    # A long change reaches a_max and takes about |dv| / a_max + a_max / j_max.
    dv = abs(target[1] - v0[1])
    arrive = np.argmax(v[:, 1] == target[1]) * T
    assert arrive == pytest.approx(dv / a_max + a_max / j_max, abs=0.05)


def test_a_velocity_ramps_future_is_what_it_then_flies_and_follows_a_new_target():
    """The run ahead is the recursion itself (bit-equal), sliced while it flies; a new target, new limits or a
    state it did not plan (a reset) run it again from where the ramp is."""
    T = 0.005
    r = VelocityRamp(T)
    ahead = r.future((0.5, 0.0, -0.2), 600, 1.0, 1.0)
    flown = []
    for k in range(600):
        if k % 97 == 0:                       # sliced mid-flight: the rest of the same run
            assert np.array_equal(r.future((0.5, 0.0, -0.2), 600 - k, 1.0, 1.0), ahead[:, k:])
        flown.append(r.step((0.5, 0.0, -0.2), 1.0, 1.0))
    assert np.array_equal(np.array(flown).T, ahead)
    assert np.array_equal(r.future((0.5, 0.0, -0.2), 3, 1.0, 1.0), np.array([[0.5] * 3, [0.0] * 3, [-0.2] * 3]))
    for change in (lambda: None, lambda: r.reset((0.1, 0.0, 0.0))):
        change()
        ahead = r.future((-0.5, 0.2, 0.0), 400, 2.0, 4.0)
        fresh = VelocityRamp(T)
        fresh.v, fresh.a = list(r.v), list(r.a)
        assert np.array_equal(np.array([fresh.step((-0.5, 0.2, 0.0), 2.0, 4.0) for _ in range(400)]).T, ahead)
    with pytest.raises(ValueError, match="j_max"):
        r.step((0.0, 0.0, 0.0), 1.0, float("nan"))


def test_a_velocity_ramp_chasing_a_moving_or_huge_target_keeps_its_limits_and_a_bounded_run_ahead():
    """A target that moves every period (a noisy one, one moved closer than the ramp can brake for) is passed
    and met back within 2 j_max and a_max; a huge one is run ahead only as far as the window reaches."""
    T, a_max, j_max = 0.005, 3.0, 8.0
    rng = np.random.default_rng(3)
    r = VelocityRamp(T, axes=1)
    targets = [5.0] * 100 + [None] + list(0.5 + 0.01 * rng.standard_normal(600)) + [2.0] * 400
    v, a_seen = [0.0], []
    for t in targets:
        t = v[-1] + 0.01 if t is None else t                 # moved just ahead of a ramp accelerating at a_max
        r.future((t,), 100, a_max, j_max)
        v.append(r.step((t,), a_max, j_max)[0])
        a_seen.append(r.a[0])
    acc = np.diff(v) / T
    assert np.all(np.abs(acc) <= a_max * (1 + 1e-9))
    assert np.all(np.abs(np.diff(acc)) / T <= 2.0 * j_max * (1 + 1e-9))
    assert v[-1] == 2.0 and a_seen[-1] == 0.0                  # and it arrives, at rest
    huge = VelocityRamp(T)
    w = huge.future((1e30, -1e30, 0.0), 400, 1.0, 1.0)
    assert w.shape == (3, 400) and huge._run.shape[1] <= 800
    for _ in range(1000):
        huge.step((1e30, -1e30, 0.0), 1.0, 1.0)
        w = huge.future((1e30, -1e30, 0.0), 400, 1.0, 1.0)
    assert huge._run.shape[1] <= 800
    flown = np.array([huge.step((1e30, -1e30, 0.0), 1.0, 1.0) for _ in range(5)]).T
    assert np.array_equal(flown, w[:, :5]) and flown[0, -1] > 4.0 and flown[1, -1] < -4.0   # 5 s in, at a_max


def test_limits_take_speed_and_accel_together():
    seg = [{"type": "hold", "duration": 1.0}]
    m = build_mission({"limits": {"speed": 1.0, "accel": 2.0}, "segments": seg})
    assert (m.limits.speed, m.limits.accel) == (1.0, 2.0)
    with pytest.raises(ConfigError, match="speed and accel go together"):
        build_mission({"limits": {"speed": 1.0}, "segments": seg}, "m.yaml")
    with pytest.raises(ValueError):
        ReferenceShaper(0.0, 1.0, 0.005)


def test_the_control_step_flies_the_shaped_reference_and_records_the_missions():
    from companion.flightplan import plan_for
    from companion.offboard.step import ControlStep, VehicleState
    seg = [{"type": "step", "position": [1.0, 0.0, 2.0], "duration": 5.0}]
    shaped = ControlStep(plan_for(build_mission({"limits": {"speed": 0.5, "accel": 1.0}, "segments": seg})), 0.5)
    plain = ControlStep(plan_for(build_mission({"segments": seg})), 0.5)
    for c in (shaped, plain):
        c.start(VehicleState(0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0))
        c.step(VehicleState(5000, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0))
    assert plain.shaper is None and shaped.shaper.r[0] == pytest.approx(1.0 * 0.005 ** 2, abs=1e-12)
    assert shaped.last_row[3:6] == plain.last_row[3:6] == (1.0, 0.0, 2.0)       # the record keeps the mission's
    assert abs(shaped.last_row[18]) < abs(plain.last_row[18])                   # but the loop flew a gentler one
