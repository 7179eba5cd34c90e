"""The batch simulator reproduces the scalar runs draw by draw (IAE and final state, noise included)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.metrics import AXES
from sim_bridge.batch import (
    PERTURBATION_FIELDS,
    case_for,
    fly_batch,
    fly_scalar,
    perturbation_array,
)
from sim_bridge.batch.case import MODELS
from sim_bridge.dynamics import Perturbation, noise_hold
from sim_bridge.experiment import run_experiment
from sim_bridge.robustness import perturbations

CONTROLLERS = ("adrc-gpc", "adrc", "pid")
TOL = 1e-9


def _close(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    same_inf = np.isinf(a) & (a == b)
    return bool(np.all(same_inf | (np.abs(a - b) <= TOL * np.maximum(1.0, np.abs(b)))))


@pytest.fixture(scope="module")
def draws():
    # +-20 % draws of m, kf, J (the robustness set); seeded.  Vehicle i measures with noise seed [11, i].
    return perturbations(5, 0.2, 11)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_scalar_definition_is_run_experiment_on_the_paper_profile(controller, model):
    """Model paper: run_experiment itself; model wire: run_experiment over the wire (reproduce --wire)."""
    case = case_for("disturbance", "paper", duration=1.0, model=model)
    p = Perturbation(m=0.15, kf=-0.1, Jx=0.2, Jy=-0.05, Jz=0.1)
    exp = case.experiment
    exp = dataclasses.replace(exp, spec=dataclasses.replace(exp.spec, duration=1.0),
                              conditions=dataclasses.replace(exp.conditions, perturbation=p))
    ref = run_experiment(exp, controller, seed=[3, 1], wire=case.wire)
    got = fly_scalar(case, controller, p, [3, 1])
    assert got.iae == ref.iae
    assert np.array_equal(got.state, ref.state)
    assert np.array_equal(got.command, ref.command)


@pytest.mark.parametrize("profile,experiment,model", [
    ("paper", "disturbance", "wire"), ("paper", "setpoint", "wire"), ("paper", "setpoint", "paper"),
    ("paper", "disturbance", "paper"), ("realistic", "setpoint", "wire"), ("realistic", "disturbance", "paper")])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_batch_equals_scalar_draw_by_draw(profile, experiment, model, controller, draws):
    # Truncated runs (1.5 s = 300 periods).  The disturbance experiment has the noise of Section V-B and the
    # disturbances of eq. (50); the realistic profile adds thrust, tilt and rotor voltage limits and the ground;
    # the wire model the float32 fields, the companion's start and clock and the wire's thrust range.
    case = case_for(experiment, profile, duration=1.5, model=model)
    seeds = [[11, i] for i in range(len(draws))]
    batch = fly_batch(case, controller, draws, seeds)
    for i, p in enumerate(draws):
        one = fly_scalar(case, controller, p, seeds[i])
        assert _close(batch.iae[i], [one.iae[a] for a in AXES]), (i, batch.iae[i], one.iae)
        assert _close(batch.final_state[i], one.final_state), (i, batch.final_state[i], one.final_state)
        assert batch.periods[i] == one.periods
        assert (batch.stable[i], batch.settled[i], batch.diverged[i], batch.on_ground[i]) == \
            (one.stable, one.settled, one.diverged, one.on_ground)
        assert np.array_equal(batch.window_peak[i], one.window_peak)


@pytest.mark.parametrize("convention,sample_time,hold", [("simulink", 0.1, 20), ("per-period", 0.005, 1)])
def test_batch_equals_scalar_under_either_noise_convention(convention, sample_time, hold, draws):
    # Simulink's band-limited white noise (the experiments' default: each sample held Ts / T = 20 periods) and a
    # sample every period: vehicle i's samples are the scalar run's, held over the same periods.
    case = case_for("disturbance", "paper", duration=0.6)
    exp = case.experiment
    noise = dataclasses.replace(exp.conditions.noise, convention=convention, sample_time=sample_time)
    case = dataclasses.replace(case, experiment=dataclasses.replace(
        exp, conditions=dataclasses.replace(exp.conditions, noise=noise)))
    assert noise_hold(case.experiment.conditions.noise, case.T) == hold
    seeds = [[7, i] for i in range(3)]
    batch = fly_batch(case, "adrc-gpc", draws[:3], seeds)
    for i, p in enumerate(draws[:3]):
        one = fly_scalar(case, "adrc-gpc", p, seeds[i])
        assert np.array_equal(batch.final_state[i], one.final_state), (i, convention)
        assert _close(batch.iae[i], [one.iae[a] for a in AXES])
    other = "per-period" if convention == "simulink" else "simulink"
    flipped = dataclasses.replace(case, experiment=dataclasses.replace(case.experiment, conditions=dataclasses.replace(
        case.experiment.conditions, noise=dataclasses.replace(noise, convention=other))))
    same = np.array_equal(fly_batch(flipped, "adrc-gpc", draws[:1], seeds[:1]).final_state[0], batch.final_state[0])
    assert same == (sample_time == case.T)      # held Ts / T periods: the same noise only when Ts = T


@pytest.mark.parametrize("model", MODELS)
def test_a_diverging_vehicle_stops_where_its_scalar_run_stops(draws, model):
    # The GPC fed the lagging forward-Euler ESOs' z1 diverges within 0.1 s: the commands leave 1e9, |z| leaves 1e6,
    # or an angle becomes infinite within a period's RK4 (where the scalar integrator's sine raises and its run
    # keeps the state of the period's start); over the wire also where the position error passes max_error or the
    # measured state is no longer finite (no ODOMETRY the companion takes).
    case = case_for("setpoint", "paper", duration=0.5, model=model)
    c = case.control
    z1 = {n: dataclasses.replace(getattr(c, n), gpc=dataclasses.replace(getattr(c, n).gpc, feedback="estimate"))
          for n in ("position", "attitude")}
    case = dataclasses.replace(case, control=dataclasses.replace(c, **z1))
    seeds = [[3, i] for i in range(len(draws))]
    batch = fly_batch(case, "adrc-gpc", draws, seeds)
    assert batch.diverged.all() and (batch.periods < 100).all()
    for i, p in enumerate(draws):
        one = fly_scalar(case, "adrc-gpc", p, seeds[i])
        assert one.diverged and batch.periods[i] == one.periods, i
        assert np.array_equal(batch.final_state[i], one.final_state, equal_nan=True), (i, batch.final_state[i],
                                                                                        one.final_state)
    if model == "paper":
        assert np.isfinite(batch.final_state).all()     # each stopped before its state became infinite or NaN


@pytest.mark.parametrize("angles", ["measured", "measured-bounded"])
def test_eq4_at_the_measured_angles_flies_as_the_scalar_run(angles, tmp_path):
    """``readings.angles`` is the position loop's ``thrust_angles``: the batch divides U_z by the measured
    attitude as the scalar loop does, draw by draw (Table 3's conditions and noise)."""
    import yaml
    from companion.experiment import experiment_path
    data = yaml.safe_load(experiment_path("disturbance").read_text())
    data["readings"] = {"angles": angles}
    (tmp_path / "experiment.yaml").write_text(yaml.safe_dump(data))
    measured = case_for(str(tmp_path / "experiment.yaml"), "paper", duration=1.0)
    case = case_for("disturbance", "paper", duration=1.0)
    assert measured.control.position.thrust_angles == angles
    draws = [Perturbation(), Perturbation(m=0.2, kf=-0.2, Jx=0.2), Perturbation(m=-0.2, Jy=-0.2, Jz=0.2)]
    seeds = [[5, i] for i in range(len(draws))]
    batch = fly_batch(measured, "adrc-gpc", draws, seeds)
    plain = fly_batch(case, "adrc-gpc", draws, seeds)
    assert not np.array_equal(batch.final_state, plain.final_state)       # the reading did act
    for i, p in enumerate(draws):
        one = fly_scalar(measured, "adrc-gpc", p, seeds[i])
        assert batch.diverged[i] == one.diverged and batch.periods[i] == one.periods, i
        assert np.array_equal(batch.final_state[i], one.final_state, equal_nan=True), i
        for a, v in one.iae.items():
            assert batch.iae[i][AXES.index(a)] == pytest.approx(v, rel=1e-9, abs=1e-12), (i, a)


def test_noise_is_drawn_per_vehicle_and_matters():
    case = case_for("disturbance", "paper", duration=0.5)
    pa = perturbation_array([Perturbation()] * 3)
    b = fly_batch(case, "adrc-gpc", pa, [[1, 0], [1, 0], [1, 1]])
    assert np.array_equal(b.final_state[0], b.final_state[1])       # same seed, same flight
    assert not np.array_equal(b.final_state[0], b.final_state[2])   # another seed, other noise


def test_chunks_do_not_change_any_vehicle(draws):
    case = case_for("disturbance", "realistic", duration=1.0)
    seeds = [[5, i] for i in range(len(draws))]
    whole = fly_batch(case, "adrc-gpc", draws, seeds)
    head = fly_batch(case, "adrc-gpc", draws[:2], seeds[:2])
    tail = fly_batch(case, "adrc-gpc", draws[2:], seeds[2:])
    for f in ("iae", "final_state", "window_peak"):
        assert np.array_equal(getattr(whole, f), np.concatenate([getattr(head, f), getattr(tail, f)]))


def test_the_realistic_case_is_the_missions_experiment_segment():
    case = case_for("setpoint", "realistic")
    assert case.initial_position == (0.0, 0.0, 2.0)            # after the take-off to 2 m
    assert case.voltage_limits == (0.0, 9.8) and case.ground_z == 0.0 and case.tilt_max == 0.6
    assert case.limits.u1_min == 0.0 and math.isclose(case.limits.u1_max, 0.8 * 9.8 / 0.5)
    assert case.limits.tilt_max == 0.2
    assert case.control.position.gpc.constraints == "none"     # the airframe's design: the closed-form law
    ref = case.reference()
    assert np.allclose(ref[0], [-1.0, -1.0, 1.0, 1.0])        # (0, 0, 0) from (1, 1, 1), relative to (0, 0, 2)


def test_the_constrained_gpc_is_refused_with_the_reason():
    case = case_for("setpoint", "realistic", duration=0.1)
    c = case.control
    qp = dataclasses.replace(case, control=dataclasses.replace(
        c, position=dataclasses.replace(c.position, gpc=dataclasses.replace(c.position.gpc, constraints="qp"))))
    with pytest.raises(ValueError, match="gpc.constraints: qp is not supported by batch runs"):
        fly_batch(qp, "adrc-gpc", [Perturbation()], [0])
    fly_batch(qp, "adrc", [Perturbation()], [0])       # the other laws do not use it


def test_perturbation_array_order():
    p = Perturbation(m=0.1, kf=0.2, Jx=0.3, Jy=0.4, Jz=0.5, ka=0.6, kc=0.7)
    assert perturbation_array([p])[:, 0].tolist() == [getattr(p, f) for f in PERTURBATION_FIELDS]


def test_standard_coupling_and_the_unperturbed_vehicle(draws):
    # coupling: standard (the Euler-Lagrange terms) and a vehicle with no perturbation (the identity input map).
    case = case_for("disturbance", "paper", duration=1.0)
    exp = case.experiment
    vehicle = dataclasses.replace(exp.conditions.vehicle, coupling="standard", Jy=1.4)
    case = dataclasses.replace(case, experiment=dataclasses.replace(
        exp, conditions=dataclasses.replace(exp.conditions, vehicle=vehicle)))
    vehicles = [Perturbation(), *draws[:2]]
    batch = fly_batch(case, "adrc-gpc", vehicles, [[2, i] for i in range(3)])
    for i, p in enumerate(vehicles):
        one = fly_scalar(case, "adrc-gpc", p, [2, i])
        assert np.array_equal(batch.final_state[i], one.final_state)
        assert _close(batch.iae[i], [one.iae[a] for a in AXES])
