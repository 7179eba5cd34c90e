"""Quadrotor dynamics, eq. (1)-(2), disturbances eq. (50), noise."""
import math

import numpy as np
import pytest

from sim_bridge.dynamics import (DisturbanceParams, MeasurementNoise, NoiseParams, Perturbation, QuadrotorDynamics,
                                 QuadrotorParams, allocation_matrix, inputs_from_voltages, paper_disturbance,
                                 voltages_from_inputs)

G = 9.8


def fly(U, seconds=1.0, attitude=(0.0, 0.0, 0.0), rates=None, **kw):
    d = QuadrotorDynamics(**kw)
    d.reset((0.0, 0.0, 0.0), attitude)
    if rates is not None:
        d.s[9:12] = list(rates)
    for _ in range(int(round(seconds / 0.005))):
        d.advance(U, 0.005)
    return d


def test_hover_is_an_equilibrium():
    d = fly((G, 0.0, 0.0, 0.0), 5.0)
    assert max(abs(v) for v in d.s) < 1e-12


def test_free_fall_with_drag_matches_closed_form():
    t, a = 2.0, 0.012 / 2.0
    d = fly((0.0, 0.0, 0.0, 0.0), t)
    vz = -G / a * (1 - math.exp(-a * t))
    z = -G / a * (t - (1 - math.exp(-a * t)) / a)
    assert d.velocity[2] == pytest.approx(vz, rel=1e-9)
    assert d.position[2] == pytest.approx(z, rel=1e-9)


@pytest.mark.parametrize("attitude,axis,sign", [
    ((0.0, 0.2, 0.0), 0, +1),            # pitch up (theta > 0) accelerates +x (North)
    ((0.2, 0.0, 0.0), 1, -1),            # roll right (phi > 0) accelerates -y (East, since y is West)
    ((0.0, 0.2, math.pi / 2), 1, +1),    # yawed 90 deg, pitch accelerates +y
    ((0.2, 0.0, math.pi / 2), 0, +1),    # yawed 90 deg, roll accelerates +x
])
def test_sign_of_translational_terms(attitude, axis, sign):
    d = QuadrotorDynamics()
    d.reset((0, 0, 0), attitude)
    d.advance((G, 0, 0, 0), 0.005)
    assert math.copysign(1, d.velocity[axis]) == sign
    assert abs(d.velocity[axis]) > 1e-4


@pytest.mark.parametrize("idx,U", [(9, (G, 1.0, 0, 0)), (10, (G, 0, 1.0, 0)), (11, (G, 0, 0, 1.0))])
def test_attitude_inputs_accelerate_their_own_axis(idx, U):
    d = fly(U, 0.1)
    assert d.s[idx] == pytest.approx(0.1, rel=1e-2)
    others = [i for i in (9, 10, 11) if i != idx]
    assert all(abs(d.s[i]) < 1e-12 for i in others)


def test_drag_terms_slow_the_motion():
    for idx in (6, 9):
        d = QuadrotorDynamics()
        d.reset((0, 0, 0), (0, 0, 0))
        d.s[idx] = 1.0
        d.advance((G, 0, 0, 0), 0.1)
        assert 0 < d.s[idx] < 1.0


def test_gyroscopic_coupling_sign_of_printed_eq1():
    # (Jz - Jx)/Jy * theta' psi' = +1 * theta' psi' drives theta'' (eq. (1) as printed).
    d = QuadrotorDynamics()
    d.reset((0, 0, 0), (0, 0, 0))
    d.s[10], d.s[11] = 1.0, 1.0
    w0 = d.s[10]
    d.advance((G, 0, 0, 0), 0.001)
    kf_j = 0.012 / 1.25
    assert (d.s[10] - w0) / 0.001 == pytest.approx(1.0 - kf_j, rel=1e-2)


def test_allocation_round_trip_and_structure():
    p = QuadrotorParams()
    rng = np.random.default_rng(0)
    for _ in range(20):
        U = rng.normal(size=4) * [10, 1, 1, 1]
        np.testing.assert_allclose(inputs_from_voltages(p, voltages_from_inputs(p, U)), U, rtol=1e-12, atol=1e-12)
    M = allocation_matrix(p)
    assert np.allclose(M[0], p.ka / p.m)
    # hover voltage with k_a = 1: 4 V ka/m = g
    np.testing.assert_allclose(voltages_from_inputs(p, [G, 0, 0, 0]), [G * p.m / 4 / p.ka] * 4)


def test_perturbation_changes_input_gain_through_nominal_allocation():
    d = QuadrotorDynamics(perturbation=Perturbation(m=0.1))
    d.reset((0, 0, 0), (0, 0, 0))
    d.advance((G, 0, 0, 0), 0.005)
    assert d.applied_inputs[0] == pytest.approx(G / 1.1)


def test_voltage_limits_clip_the_applied_input():
    d = QuadrotorDynamics(voltage_limits=(0.0, 8.0))
    d.reset((0, 0, 0), (0, 0, 0))
    d.advance((100.0, 0, 0, 0), 0.005)
    assert d.applied_inputs[0] == pytest.approx(4 * 8.0 / 2.0)
    assert max(d.voltages) == pytest.approx(8.0)


def test_ground_plane_holds_a_vehicle_without_thrust():
    d = QuadrotorDynamics(ground_z=0.0)
    d.reset((0, 0, 0), (0, 0, 0))
    for _ in range(100):
        d.advance((0.0, 0, 0, 0), 0.005)
    assert d.position[2] == 0.0 and d.on_ground


def test_a_vehicle_that_lands_tilted_rests_level_and_keeps_its_heading():
    """Ground contact levels a landed vehicle (roll and pitch those of the ground plane, as its legs set it
    down; the heading stays): landing at 10 and -5 degrees, it rests at 0, 0, and a torque while it rests
    does not tilt it (the attitude it would integrate from a torque is the ground's)."""
    d = QuadrotorDynamics(ground_z=0.0)
    d.reset((0, 0, 0.3), (math.radians(10), math.radians(-5), 0.4))
    for _ in range(100):
        d.advance((0.5 * G, 0, 0, 0), 0.005)
    assert d.on_ground and d.attitude[0] == 0.0 and d.attitude[1] == 0.0 and d.attitude[2] == 0.4
    for _ in range(200):                                  # motors at idle, a roll and pitch torque commanded
        d.advance((0.3 * G, 2.0, -2.0, 0.0), 0.005)
    assert d.on_ground and d.attitude[0] == 0.0 and d.attitude[1] == 0.0
    for _ in range(100):                                  # and it still climbs level on thrust
        d.advance((1.5 * G, 0, 0, 0), 0.005)
    assert d.position[2] > 0.5 and abs(d.attitude[0]) < 1e-12 and abs(d.attitude[1]) < 1e-12


def test_paper_disturbance_eq50():
    d1, d2, d3 = paper_disturbance(1.0)
    assert d1 == 1.0
    assert d2 == pytest.approx(1 + math.cos(0.3))
    assert d3 == pytest.approx(0.5 + 2 * math.cos(0.9) + math.cos(0.3))
    assert paper_disturbance(4.0)[0] == -1.0   # sin(3.6) < 0


def test_disturbance_moves_attitude():
    a = fly((G, 0, 0, 0), 0.5, disturbance=DisturbanceParams(kind="paper"))
    assert a.attitude[0] > 0.05


def test_noise_variance_is_power_over_sample_time():
    n = MeasurementNoise(NoiseParams(position_power=5e-8, attitude_power=1e-7, sample_time=0.005), seed=4)
    x = np.array([n.sample() for _ in range(20000)])
    assert x[:, :3].std() == pytest.approx(math.sqrt(5e-8 / 0.005), rel=0.03)
    assert x[:, 3:].std() == pytest.approx(math.sqrt(1e-7 / 0.005), rel=0.03)


def test_noise_is_seeded():
    p = NoiseParams(position_power=1e-6)
    a = [MeasurementNoise(p, 7).sample() for _ in range(3)]
    b = [MeasurementNoise(p, 7).sample() for _ in range(3)]
    c = MeasurementNoise(p, 8).sample()
    assert a == b and a[0] != c


def test_advance_rejects_non_multiple_duration():
    with pytest.raises(ValueError, match="whole number"):
        QuadrotorDynamics().advance((G, 0, 0, 0), 0.0055)


def test_mixer_gives_up_yaw_before_roll_and_pitch():
    d = QuadrotorDynamics(voltage_limits=(0.0, 9.8))
    d.reset((0, 0, 0), (0, 0, 0))
    d.advance((G, 0.5, -0.3, 100.0), 0.005)   # an impossible yaw demand
    U1, U2, U3, U4 = d.applied_inputs
    assert (U1, U2, U3) == pytest.approx((G, 0.5, -0.3), rel=1e-9)
    assert 0 < U4 < 100.0
    assert all(0.0 <= v <= 9.8 for v in d.voltages)


def test_mixer_shifts_thrust_to_keep_attitude_authority_at_full_throttle():
    d = QuadrotorDynamics(voltage_limits=(0.0, 9.8))
    d.reset((0, 0, 0), (0, 0, 0))
    d.advance((2 * G, 2.0, 0.0, 0.0), 0.005)    # full thrust plus a roll demand
    U1, U2, U3, U4 = d.applied_inputs
    assert U2 == pytest.approx(2.0) and U1 < 2 * G


def _reference_rk4(p, U, s, t, dt, n, disturbed, standard):
    """Textbook RK4 on eq. (1) written as one vector field, for checking the generated integrator."""
    U1, U2, U3, U4 = U
    a = p.kf / p.m

    def f(s, t):
        x, y, z, ph, th, ps, vx, vy, vz, wp, wt, wy = s
        d = paper_disturbance(t) if disturbed else (0.0, 0.0, 0.0)
        c1 = wt * wy
        c2, c3 = (wp * wy, wp * wt) if standard else (c1, c1)
        return np.array([vx, vy, vz, wp, wt, wy,
                         U1 * (math.sin(th) * math.cos(ph) * math.cos(ps) + math.sin(ph) * math.sin(ps)) - a * vx,
                         U1 * (math.sin(th) * math.cos(ph) * math.sin(ps) - math.sin(ph) * math.cos(ps)) - a * vy,
                         U1 * math.cos(ph) * math.cos(th) - p.g - a * vz,
                         (p.Jy - p.Jz) / p.Jx * c1 - p.kf / p.Jx * wp + U2 + d[0],
                         (p.Jz - p.Jx) / p.Jy * c2 - p.kf / p.Jy * wt + U3 + d[1],
                         (p.Jx - p.Jy) / p.Jz * c3 - p.kf / p.Jz * wy + U4 + d[2]])

    s = np.array(s, float)
    for _ in range(n):
        k1 = f(s, t)
        k2 = f(s + dt / 2 * k1, t + dt / 2)
        k3 = f(s + dt / 2 * k2, t + dt / 2)
        k4 = f(s + dt * k3, t + dt)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return s


@pytest.mark.parametrize("disturbed", [False, True])
@pytest.mark.parametrize("coupling", ["paper", "standard"])
def test_generated_integrator_is_textbook_rk4(disturbed, coupling):
    p = QuadrotorParams(coupling=coupling, Jx=1.1, Jy=1.4)   # unequal inertias exercise every coupling term
    d = QuadrotorDynamics(p, disturbance=DisturbanceParams(kind="paper" if disturbed else "none"))
    d.reset((1.0, -2.0, 3.0), (0.3, -0.2, 0.5), t=1.3)
    d.s[6:12] = [0.5, -0.4, 0.2, 0.7, -0.6, 0.9]
    s0, U = list(d.s), (11.0, 0.8, -0.5, 0.3)
    d.advance(U, 0.005)
    ref = _reference_rk4(p, U, s0, 1.3, 0.001, 5, disturbed, coupling == "standard")
    np.testing.assert_allclose(d.s, ref, rtol=1e-12, atol=1e-12)
    assert d.t == pytest.approx(1.305)
