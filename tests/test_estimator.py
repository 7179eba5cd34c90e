"""What the vehicle publishes as its estimate (sim_bridge/estimator.py): late, held at a GPS's rate, noisy."""
from __future__ import annotations

import numpy as np
import pytest

from companion.control.schema import ConfigError
from sim_bridge.conditions import check_control_period
from sim_bridge.estimator import EstimatorModel, EstimatorParams

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
T = 0.005


def _ramp(k):
    return (0.01 * k, -0.02 * k, 1.0 + 0.001 * k, 0.001 * k, 0.0, 0.5), (2.0, -4.0, 0.2), (0.2, 0.0, 0.0)


def test_the_published_state_is_the_state_latency_ago():
    est = EstimatorModel(EstimatorParams(latency=0.02), T)
    out = [est.step(*_ramp(k)) for k in range(50)]
    for k in range(4, 50):
        assert out[k][0] == pytest.approx(_ramp(k - 4)[0], abs=0) and out[k][1] == _ramp(k - 4)[1]
    assert out[0][0] == _ramp(0)[0]                       # before it fills: the oldest there is


def test_the_position_changes_at_its_rate_and_the_rest_every_period():
    est = EstimatorModel(EstimatorParams(position_rate=10.0), T)
    out = [est.step(*_ramp(k)) for k in range(100)]
    xs = [o[0][0] for o in out]
    assert xs[:20] == [xs[0]] * 20 and xs[20] == pytest.approx(0.2) and len(set(xs)) == 5
    assert [o[0][3] for o in out] == [_ramp(k)[0][3] for k in range(100)]        # attitude every period


def test_noise_and_drift_have_their_stated_spread_and_their_own_seed():
    p = EstimatorParams(position_noise=0.02, attitude_noise=0.01, velocity_noise=0.1, seed=5)
    est = EstimatorModel(p, T)
    out = [est.step(*_ramp(0)) for _ in range(20000)]
    pos = np.array([o[0][:3] for o in out]) - np.array(_ramp(0)[0][:3])
    att = np.array([o[0][3:] for o in out]) - np.array(_ramp(0)[0][3:])
    vel = np.array([o[1] for o in out]) - np.array(_ramp(0)[1])
    assert pos.std(0) == pytest.approx([0.02] * 3, rel=0.05) and att.std(0) == pytest.approx([0.01] * 3, rel=0.05)
    assert vel.std(0) == pytest.approx([0.1] * 3, rel=0.05) and np.abs(pos.mean(0)).max() < 1e-3
    again = EstimatorModel(p, T)
    assert [again.step(*_ramp(0)) for _ in range(10)] == out[:10]
    drift = EstimatorModel(EstimatorParams(position_drift=0.5, drift_time=2.0, seed=1), T)
    bias = np.array([drift.step(*_ramp(0))[0][0] for _ in range(int(400 / T))])
    lag = int(2.0 / T)
    b = bias - bias.mean()
    assert b.std() == pytest.approx(0.5, rel=0.25)
    assert float(np.dot(b[:-lag], b[lag:]) / np.dot(b, b)) == pytest.approx(np.exp(-1), abs=0.12)


def test_colored_errors_keep_their_spread_and_decorrelate_over_noise_time():
    """noise_time > 0 (EKF2's output predictor): each error is a Gauss-Markov process, its std as stated and its
    autocorrelation exp(-lag / noise_time); one period apart it is nearly the same error, not a new draw."""
    p = EstimatorParams(position_noise=0.002, velocity_noise=0.012, attitude_noise=0.0005, noise_time=0.25, seed=3)
    est = EstimatorModel(p, T)
    out = [est.step(*_ramp(0)) for _ in range(int(600 / T))]
    err = np.hstack([np.array([o[0] for o in out]) - np.array(_ramp(0)[0]),
                     np.array([o[1] for o in out]) - np.array(_ramp(0)[1])])
    assert err.std(0) == pytest.approx([0.002] * 3 + [0.0005] * 3 + [0.012] * 3, rel=0.1)
    e = err - err.mean(0)
    for lag, want in ((1, np.exp(-T / 0.25)), (50, np.exp(-50 * T / 0.25))):
        rho = (e[:-lag] * e[lag:]).sum(0) / (e * e).sum(0)
        assert rho == pytest.approx([want] * 9, abs=0.06), (lag, rho)
    again = EstimatorModel(p, T)
    assert [again.step(*_ramp(0)) for _ in range(10)] == out[:10]
    held = EstimatorModel(EstimatorParams(position_noise=0.002, noise_time=0.25, position_rate=10.0), T)
    xs = [held.step(*_ramp(0))[0][0] for _ in range(100)]
    assert xs[:20] == [xs[0]] * 20 and len(set(xs)) == 5                  # read at the GPS's rate, held


def test_the_vehicle_publishes_its_estimate_and_flies_on_its_measurement(tmp_path):
    """A take-off with 30 ms of latency: what the vehicle publishes (ODOMETRY's source) is its state six periods
    before; its own measurement (what its loops use) is the state now."""
    import yaml

    from sim_bridge.inprocess import fly_mission
    from sim_bridge.robustness import mission_plan
    m = yaml.safe_load(open(ROOT / "companion/missions/x500-step.yaml"))
    m["conditions"] = {"estimator": {"latency": 0.03, "noise_time": 0.0, "position_noise": 0.0, "velocity_noise": 0.0,
                                     "attitude_noise": 0.0}}                  # late only: the profile's errors off
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(m))
    plan = mission_plan(str(tmp_path / "m.yaml"), None, None)
    rec = []
    fly_mission(plan.flight, plan.vehicle, max_time=2.0,
                on_period=lambda v, c: rec.append((v.published_state()[0], v.true_state()[0], v.meas[2])))
    assert plan.vehicle.conditions.estimator.latency == 0.03
    published, truth = np.array([r[0] for r in rec]), np.array([r[1] for r in rec])
    assert np.ptp(truth[:, 2]) > 0.3                                   # it climbed
    # Recorded after each period's physics step: the truth is one period past the state the period published.
    np.testing.assert_array_equal(published[7:], truth[:-7])
    assert [r[2] for r in rec[1:]] == [-t[2] for t in truth[:-1]]


def test_a_latency_that_is_not_a_whole_number_of_periods_is_one_line():
    with pytest.raises(ConfigError, match="estimator.latency") as exc:
        check_control_period(T, 0.001, latency=0.0123)
    assert "\n" not in str(exc.value)
    check_control_period(T, 0.001, latency=0.04)


def test_the_wind_the_estimator_and_the_measurement_noise_draw_from_streams_of_their_own():
    """One seed number (wind-hold gives its wind and its estimator seed 1) gives each model its own stream: none of
    the estimator's or the measurement noise's first numbers is among the turbulence's first block (with one
    PCG64(1) for both, the estimator's 6th number was the turbulence's 1st)."""
    from sim_bridge.wind import Wind, WindParams
    w = Wind(WindParams(speed=5.0, turbulence="moderate", seed=1), 0.005)
    w.step()                                                   # draws its first block of 1024 x 3
    turbulence = {x for row in w._z for x in row}
    est = EstimatorModel(EstimatorParams(position_noise=0.005, seed=1), 0.005)
    assert not set(est._rng.standard_normal(64).tolist()) & turbulence
    assert not set(np.random.default_rng(1).standard_normal(64).tolist()) & turbulence   # sim_bridge.dynamics
    again = Wind(WindParams(speed=5.0, turbulence="moderate", seed=1), 0.005)
    again.step()
    assert again._z == w._z                                    # seeded


_EKF2_LIKE = {"latency": 0.0, "noise_time": 0.25, "position_noise": 0.002, "velocity_noise": 0.012,
              "attitude_noise": 0.0005}
_AS_IT_IS = dict.fromkeys(_EKF2_LIKE, 0.0)


@pytest.mark.parametrize("mission, expected", [
    ("step", _EKF2_LIKE), ("x500-step", _EKF2_LIKE), ("wind-hold", {**_EKF2_LIKE, "latency": 0.02}),
    ("realistic-setpoint", _AS_IT_IS), ("x500-identify", _AS_IT_IS), ("setpoint", _AS_IT_IS)])
def test_the_realistic_and_x500_profiles_publish_an_ekf2_like_estimate_and_an_experiment_the_state(mission, expected):
    """The estimate a mission's vehicle publishes as launch resolves it: the realistic and x500 profiles' EKF2-like
    one (wind-hold 20 ms late over it), the state as it is for a paper experiment on any profile and for the
    identification flight, and the paper's profile's none."""
    import argparse

    from sim_bridge.launch import add_arguments, plan_from_args
    p = argparse.ArgumentParser()
    add_arguments(p)
    est = plan_from_args(p.parse_args(["--mission", mission])).vehicle.conditions.estimator
    assert {k: getattr(est, k) for k in expected} == expected
    assert est.position_drift == 0.0 and est.position_rate == 0.0
