"""Wind and drag (sim_bridge/wind.py, sim_bridge/rotorcraft.py), the wind-hold mission and the position ESOs'
estimate of the wind's force beside the force the vehicle applied."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.airframe import load_airframe
from companion.control.schema import ConfigError
from companion.offboard.record import ROW_NAMES
from sim_bridge.config import load_profile_data, load_vehicle_config, merge, vehicle_config_from_mapping
from sim_bridge.inprocess import fly_mission
from sim_bridge.launch.report import disturbance_figure, disturbance_series, vehicle_mass
from sim_bridge.robustness import mission_plan
from sim_bridge.rotorcraft import RotorcraftDynamics
from sim_bridge.wind import GustParams, Wind, WindParams, dryden_scales

T = 0.005


def test_the_dryden_scales_are_mil_f_8785cs_at_6_m():
    """Moderate: W20 30 kt; at h = 6 m (19.7 ft) sigma_w = 0.1 W20, L_w = h, and the horizontal ones from the
    low-altitude forms (computed here by hand from the standard's formulas)."""
    (su, sv, sw), (lu, lv, lw) = dryden_scales("moderate", 6.0)
    h = 6.0 / 0.3048
    assert sw == pytest.approx(0.1 * 30 * 0.514444, rel=1e-9) and lw == pytest.approx(6.0, rel=1e-9)
    assert su == sv == pytest.approx(sw / (0.177 + 0.000823 * h) ** 0.4, rel=1e-9)
    assert lu == lv == pytest.approx(h / (0.177 + 0.000823 * h) ** 1.2 * 0.3048, rel=1e-9)
    assert su == pytest.approx(2.98, abs=0.01) and lu == pytest.approx(43.1, abs=0.1)
    light, severe = dryden_scales("light", 6.0)[0][2], dryden_scales("severe", 6.0)[0][2]
    assert light == pytest.approx(sw / 2) and severe == pytest.approx(1.5 * sw)


def test_turbulence_has_the_models_spread_and_the_mean_wind_its_direction():
    """10 minutes of moderate turbulence over a 5 m/s wind from the west (blowing east): the mean is the wind's,
    the spread of each component the model's (within the sampling error of 65 correlation times), and w's
    correlation time L_w / V."""
    w = Wind(WindParams(speed=5.0, direction=270.0, turbulence="moderate", seed=3), T)
    v = np.array([w.step() for _ in range(int(600 / T))])
    (su, sv, sw), (_, _, lw) = dryden_scales("moderate", 6.0)
    assert abs(v[:, 0].mean()) < 0.6 and v[:, 1].mean() == pytest.approx(5.0, abs=0.6) and abs(v[:, 2].mean()) < 0.2
    assert v[:, 1].std() == pytest.approx(su, rel=0.2) and v[:, 0].std() == pytest.approx(sv, rel=0.2)
    assert v[:, 2].std() == pytest.approx(sw, rel=0.1)
    wz = v[:, 2] - v[:, 2].mean()
    lag = int(round(lw / 5.0 / T))                       # one correlation time, L_w / V
    rho = float(np.dot(wz[:-lag], wz[lag:]) / np.dot(wz, wz))
    # The second-order form's autocorrelation (1 - V tau / (2 L)) exp(-V tau / L) at tau = L / V: exp(-1) / 2,
    # within the sampling error of 500 correlation times.
    assert abs(rho - math.exp(-1.0) / 2) < 0.08, rho
    again = Wind(WindParams(speed=5.0, direction=270.0, turbulence="moderate", seed=3), T)
    assert [again.step() for _ in range(100)] == [tuple(x) for x in v[:100].tolist()]     # seeded
    other = Wind(WindParams(speed=5.0, direction=270.0, turbulence="moderate", seed=4), T)
    assert other.step() != tuple(v[0])


def test_a_one_cosine_gust_rises_and_decays_over_its_duration():
    g = Wind(WindParams(gust=GustParams(amplitude=3.0, direction=0.0, start=1.0, duration=2.0)), T)
    v = np.array([g.step() for _ in range(int(4.0 / T))])
    t = np.arange(len(v)) * T
    assert np.all(v[(t < 1.0) | (t > 3.0)] == 0.0)
    assert v[int(round(2.0 / T)), 0] == pytest.approx(-3.0)              # from the north: blowing south
    assert v[int(round(1.5 / T)), 0] == pytest.approx(-1.5, abs=1e-9)
    assert np.all(v[:, 1:] == 0.0)


def test_rotor_drag_is_gz_sims_on_the_airspeed():
    """A level x500 with its rotors at hover speed in a 5 m/s wind from the south: each rotor pushes it north with
    |w| c v_perp (rotorDragCoefficient), the vehicle at rest; none in still air at rest."""
    a = load_airframe("x500")
    dyn = RotorcraftDynamics(a, 9.8, 0.001)
    dyn.reset((0.0, 0.0, 10.0))
    w_hover = a.rotor_speed(a.hover_throttle(9.8))
    dyn.w = [w_hover] * 4
    assert dyn.drag_force() == (0.0, 0.0, 0.0)
    dyn.air = (5.0, 0.0, 0.0)
    fx, fy, fz = dyn.drag_force()
    assert fx == pytest.approx(4 * w_hover * 8.06428e-05 * 5.0, rel=1e-9) and abs(fy) < 1e-12 and abs(fz) < 1e-12
    assert 0.2 < fx / 5.0 < 0.3                                    # about 0.25 N per m/s at hover
    body = RotorcraftDynamics(dataclasses.replace(a, rotor_drag=0.0, quadratic_drag=(0.1, 0.2, 0.3)), 9.8, 0.001)
    body.reset((0.0, 0.0, 10.0))
    body.air = (2.0, -1.0, 0.5)                                   # at rest in that wind: airspeed -air
    assert body.drag_force() == pytest.approx((0.1 * 2.0 * 2.0, -0.2 * 1.0 * 1.0, 0.3 * 0.5 * 0.5))


def test_wind_needs_an_airframe_with_airspeed_and_bad_wind_keys_are_named():
    with pytest.raises(ConfigError, match="conditions.wind") as exc:
        vehicle_config_from_mapping(merge(load_profile_data("realistic"), {"conditions": {"wind": {"speed": 3.0}}}),
                                    "test")
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="turbulence"):
        vehicle_config_from_mapping(merge(load_profile_data("x500"), {"conditions": {"wind": {"turbulence": "gale"}}}),
                                    "test")
    assert load_vehicle_config("x500").conditions.wind.calm


# ------------------------------------------------------------------------------------------- wind-hold
@pytest.fixture(scope="module")
def wind_hold():
    """wind-hold (shipped) in process with ADRC-GPC and PID: (flight, per-period (t_us, z3 x y z, drag x y z))."""
    out = {}
    for law in ("adrc-gpc", "pid"):
        plan = mission_plan("wind-hold", law, None)
        rec = []
        f = fly_mission(plan.flight, plan.vehicle, max_time=plan.flight_time + 30, hover_as_read=True,
                        on_period=lambda v, c: rec.append(v.drag_force()))
        out[law] = (plan, f, rec)
    return out


def _p95(f) -> float:
    return next(o for o in f.control.outcomes if o["type"] == "hold")["criteria"]["track_p95"]["measured"]


def test_wind_hold_adrc_gpc_rejects_turbulence_several_times_better_than_pid(wind_hold):
    """The paper's claim in the wind (and a late, noisy estimate): the 95th percentile over the last 15 s, seed 1,
    within the mission's 0.10 m (measured 0.081 m; 0.065-0.1015 m over seeds 1-8, two of them just over: README),
    the mission complete, where the PID's hold is pushed past 1 m off."""
    gpc_flight, pid_flight = wind_hold["adrc-gpc"][1], wind_hold["pid"][1]
    gpc = _p95(gpc_flight)
    assert gpc <= 0.10 and gpc_flight.completed, (gpc, gpc_flight.control.failure())
    assert [o["type"] for o in gpc_flight.control.outcomes] == ["takeoff", "hold", "land"]
    assert "hold: max_error" in pid_flight.control.failure(), pid_flight.control.failure()
    assert _p95(pid_flight) > 4 * gpc


def test_the_position_esos_estimate_is_the_wind_force_seen_through_their_bandwidth(wind_hold):
    """The ESOs' z3 (the companion's record) times the mass against the drag force the vehicle applied: over the
    hold z3 is the force through the observer's own bandwidth (omega_o^3 / (s + omega_o)^3,
    eq. (11) at the x500 design's omega_o, 1.46 rad/s): means within 0.05 N and rho >= 0.95 per horizontal axis.
    Raw, rho is lower (0.81 and 0.66 measured): Dryden's first-order along-wind form keeps a part of its variance
    above the observer's bandwidth, which it does not follow."""
    from scipy.signal import lfilter
    plan, f, drag = wind_hold["adrc-gpc"]
    rows = np.array(f.control.rows)
    n = min(len(rows), len(drag))
    hold = rows[:n, 2] == 1
    m = vehicle_mass(plan.vehicle)
    wo = plan.flight.control.position.eso.omega_o
    a = math.exp(-wo * T)
    for k, axis in enumerate("xy"):
        est = m * rows[:n, ROW_NAMES.index(f"z3_{axis}")]
        F = np.array(drag[:n])[:, k]
        seen = F
        for _ in range(3):
            seen = lfilter([1 - a], [1, -a], seen, zi=[seen[0] * a])[0]
        assert est[hold].mean() == pytest.approx(seen[hold].mean(), abs=0.05), axis        # N
        rho = float(np.corrcoef(est[hold], seen[hold])[0, 1])
        assert rho >= 0.95, (axis, rho)


def test_the_external_force_observer_is_the_raw_drag_force(wind_hold):
    """The observer beside the loop (companion.control.external: eq. (3) at the measured attitude, 12 rad/s) against
    the drag force the vehicle applied, raw, over wind-hold's hold, with the estimator's lateness and jitter: rho >=
    0.9 per horizontal axis (measured 0.970 and 0.943; the loop's own ESO, 1.46 rad/s on the commanded input, 0.81 and
    0.66), the means within 0.1 N."""
    plan, f, drag = wind_hold["adrc-gpc"]
    rows = np.array(f.control.rows)
    n = min(len(rows), len(drag))
    hold = rows[:n, 2] == 1
    m = vehicle_mass(plan.vehicle)
    for k, axis in enumerate("xy"):
        est = m * rows[:n, ROW_NAMES.index(f"ext_{axis}")]
        F = np.array(drag[:n])[:, k]
        rho = float(np.corrcoef(est[hold], F[hold])[0, 1])
        assert rho >= 0.9, (axis, rho)
        assert est[hold].mean() == pytest.approx(F[hold].mean(), abs=0.1), axis


def test_disturbance_figure_draws_both_forces(wind_hold, tmp_path):
    pytest.importorskip("matplotlib")
    plan, f, drag = wind_hold["adrc-gpc"]
    from companion.plots import save_figure
    stamps = {int(r[ROW_NAMES.index("time_usec")]): d for r, d in zip(f.control.rows, drag)}
    series = disturbance_series(f.control.rows, stamps, vehicle_mass(plan.vehicle))
    assert series is not None and series[1].shape == series[2].shape == series[3].shape
    fig = disturbance_figure(series, plan)
    notes = [t.get_text() for ax in fig.axes for t in ax.texts if t.get_gid() == "rho-note"]
    assert len(notes) == 2 and all(n.startswith("Pearson rho ") and "(external)" in n for n in notes)
    assert save_figure(fig, tmp_path / "disturbance.png").stat().st_size > 1000
    pid_plan, pid_f, pid_drag = wind_hold["pid"]
    stamps = {int(r[ROW_NAMES.index("time_usec")]): d for r, d in zip(pid_f.control.rows, pid_drag)}
    _, _, est, ext = disturbance_series(pid_f.control.rows, stamps, 2.0)
    assert np.isnan(est).all() and np.isfinite(ext).all()             # PID has no ESO; the observer is beside it


def test_flight_records_carry_the_estimates_and_older_records_still_read(tmp_path):
    """flight.csv's last columns are the position ESOs' z3, then the external-force observer's; a record written
    before either reads with NaN in their place."""
    from companion.offboard.record import FlightCsv, read_flight_csv
    row = tuple(float(i) for i in range(len(ROW_NAMES)))
    f = FlightCsv(tmp_path / "new.csv")
    f.write(row)
    f.close()
    assert read_flight_csv(tmp_path / "new.csv") == [row]
    assert ROW_NAMES[-6:] == ("z3_x", "z3_y", "z3_z", "ext_x", "ext_y", "ext_z")
    for missing in (3, 6):
        old = ROW_NAMES[:-missing]
        (tmp_path / "old.csv").write_text(",".join(old) + "\n" + ",".join("1" for _ in old) + "\n")
        (back,) = read_flight_csv(tmp_path / "old.csv")
        assert back[:-missing] == (1.0,) * len(old) and all(math.isnan(v) for v in back[-missing:])
    (tmp_path / "odd.csv").write_text(",".join(ROW_NAMES[:-1]) + "\n" + ",".join("1" for _ in ROW_NAMES[:-1]) + "\n")
    assert read_flight_csv(tmp_path / "odd.csv") == []          # not a record of any version


# ------------------------------------------------------------------------------- the wind, live (SIH_WIND_*)
def test_sih_wind_parameters_start_at_the_configured_wind_and_set_it_live():
    """SIH_WIND_N / SIH_WIND_E (PX4 SIH: the wind's speed from the north / from the east) start at the mission's
    mean wind; a set replaces the mean from the next period, on a calm vehicle too; the paper profile refuses any
    but 0, at load and live."""
    from sim_bridge.vehicle import Vehicle
    from sim_bridge.wind import NO_AIRSPEED_LIVE
    plan = mission_plan("wind-hold", "adrc-gpc", None)
    windy = Vehicle(plan.vehicle, plan.flight.control)
    assert windy.params.get("SIH_WIND_N") == pytest.approx(0.0, abs=1e-12)
    assert windy.params.get("SIH_WIND_E") == pytest.approx(-5.0)                # 5 m/s from the west
    windy.begin_period()
    assert windy.dyn.air[1] - windy.wind.turbulence[1] == pytest.approx(5.0)     # blowing east
    assert windy.set_param("SIH_WIND_E", 0.0) is None and windy.set_param("SIH_WIND_N", 3.0) is None
    windy.begin_period()
    mean = tuple(a - t for a, t in zip(windy.dyn.air, windy.wind.turbulence))
    assert mean == pytest.approx((-3.0, 0.0, 0.0), abs=1e-12)                    # from the north: blowing south
    calm = Vehicle(load_vehicle_config("x500"))
    assert calm.wind is None and calm.params.get("SIH_WIND_N") == 0.0
    assert calm.set_param("SIH_WIND_E", 2.0) is None
    calm.begin_period()
    assert calm.dyn.air == (0.0, -2.0, 0.0)
    assert calm.set_param("SIH_WIND_E", math.nan) is not None and calm.params.get("SIH_WIND_E") == 2.0
    paper = Vehicle(load_vehicle_config("paper"))
    assert paper.set_param("SIH_WIND_N", 1.0) == NO_AIRSPEED_LIVE and paper.set_param("SIH_WIND_N", 0.0) is None
    with pytest.raises(ConfigError, match="params.SIH_WIND_E") as exc:
        vehicle_config_from_mapping(merge(load_profile_data("paper"), {"params": {"SIH_WIND_E": 2.0}}), "test")
    assert "\n" not in str(exc.value)


def test_a_wind_set_in_flight_pushes_the_hovering_x500_and_its_esos_see_the_force(tmp_path):
    """An x500 hover in process, a 3 m/s wind from the north set (as a ground station's PARAM_SET would) 6 s in:
    the drag on the hovering vehicle turns south at its rotor drag (0.25 N per m/s), the position ESO's z3 x the
    mass reads that force within 15 %, and the vehicle still holds its position."""
    mission = tmp_path / "hover.yaml"
    mission.write_text("name: hover\nprofile: x500\nsegments:\n  - {type: takeoff, altitude: 2.0, speed: 1.0, "
                       "settle: 2.0}\n  - {type: hold, duration: 12.0}\n  - {type: land, speed: 0.5}\n")
    plan = mission_plan(str(mission), "adrc-gpc", None)
    rec = []

    def on_period(v, c):
        if v.t_us == 6_000_000:
            assert v.set_param("SIH_WIND_N", 3.0) is None
        rec.append((v.t_us, v.drag_force(), v.dyn.s[:2]))

    f = fly_mission(plan.flight, plan.vehicle, max_time=14.0, hover_as_read=True, on_period=on_period)
    rows = np.array(f.control.rows)
    t = np.array([r[0] for r in rec]) * 1e-6
    drag = np.array([r[1] for r in rec])
    late = (t > 11.0) & (t <= 14.0)
    assert np.all(np.abs(drag[t <= 6.0, 0]) < 0.05)                               # still air: only its motion
    assert drag[late, 0].mean() == pytest.approx(-0.75, rel=0.1)                   # N, pushed south
    z3 = rows[:, ROW_NAMES.index("z3_x")]
    stamps = rows[:, ROW_NAMES.index("time_usec")] * 1e-6
    est = vehicle_mass(plan.vehicle) * z3[(stamps > 11.0) & (stamps <= 14.0)]
    assert est.mean() == pytest.approx(drag[late, 0].mean(), rel=0.15)
    x = np.array([r[2][0] for r in rec])[late]
    assert np.all(np.abs(x) < 0.1), np.abs(x).max()                               # held against it


def test_launch_seed_seeds_the_wind_and_the_estimator_too():
    """launch --seed S: the measurement noise, the turbulence and the estimator's errors all take S (each its own
    stream of it); without it the mission's seeds stand.  A calm mission gets no wind from it."""
    from sim_bridge.launch import add_arguments, plan_from_args
    import argparse
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    seeded = plan_from_args(parser.parse_args(["--mission", "wind-hold", "--seed", "3"])).vehicle.conditions
    assert (seeded.seed, seeded.wind.seed, seeded.estimator.seed) == (3, 3, 3)
    assert seeded.wind.turbulence == "moderate" and seeded.estimator.latency == 0.02
    own = plan_from_args(parser.parse_args(["--mission", "wind-hold"])).vehicle.conditions
    assert (own.wind.seed, own.estimator.seed) == (1, 1)
    calm = plan_from_args(parser.parse_args(["--mission", "setpoint", "--seed", "4"])).vehicle.conditions
    assert calm.seed == 4 and calm.wind.calm and calm.estimator.ideal


def test_the_vehicle_reports_eq_50s_disturbance_as_its_dynamics_apply_it():
    """Vehicle.attitude_disturbance (truth.csv's dist_*): eq. (50) at the physics time, times the configured gain;
    zeros without it and on a rotor airframe, which has none."""
    from sim_bridge.dynamics import paper_disturbance
    from sim_bridge.vehicle import Vehicle
    from companion.control.params import ControllerParams
    data = merge(load_profile_data("paper"), {"conditions": {"disturbance": {"kind": "paper", "gain": 0.5}}})
    v = Vehicle(vehicle_config_from_mapping(data, "test"), ControllerParams())
    for _ in range(300):
        v.begin_period()
        v.step()
    got = v.attitude_disturbance()
    assert got == tuple(0.5 * d for d in paper_disturbance(v.dyn.t)) and any(got)
    calm = Vehicle(load_vehicle_config("paper"), ControllerParams())
    calm.begin_period()
    assert calm.attitude_disturbance() == (0.0, 0.0, 0.0)
    x500 = mission_plan("x500-step", "adrc-gpc", None)
    assert Vehicle(x500.vehicle, x500.flight.control).attitude_disturbance() == (0.0, 0.0, 0.0)


def test_truth_files_of_every_version_read(tmp_path):
    """read_truth_csv: the pose alone, the pose and the drag, and the current columns; anything else is no file."""
    from sim_bridge.launch.report import read_truth_csv, read_truth_groups
    from sim_bridge.truth import ATTITUDE_DISTURBANCE_COLUMNS, TRUTH_COLUMNS, TRUTH_VERSIONS
    assert TRUTH_VERSIONS[-1] == TRUTH_COLUMNS
    for cols in TRUTH_VERSIONS:
        path = tmp_path / "truth.csv"
        path.write_text(",".join(cols) + "\n" + ",".join(["7"] + ["1.5"] * (len(cols) - 1)) + "\n")
        assert read_truth_csv(path) == {7: (1.5, 1.5, 1.5, 1.5)}
        drag = read_truth_csv(path, ("drag_x",))
        assert drag == ({7: (1.5,)} if "drag_x" in cols else {})
        # One read for several groups: each as read alone, {} where the version lacks it.
        groups = (("x", "y", "z", "psi"), ("drag_x",), ATTITUDE_DISTURBANCE_COLUMNS)
        assert read_truth_groups(path, *groups) == [read_truth_csv(path, g) for g in groups]
    path.write_text(",".join(TRUTH_COLUMNS[:-1]) + "\n")
    assert read_truth_csv(path) == {}
