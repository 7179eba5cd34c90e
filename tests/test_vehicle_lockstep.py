"""Lockstep (docs/architecture.md): the vehicle is the clock; runs are deterministic and match the in-process runner."""
from __future__ import annotations

import time

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from companion.control.cascade import PositionController
from companion.control.schema import to_mapping
from companion.metrics import iae
from companion.reference import reference_at
from mavlink_defs import frames
from mavlink_defs.px4 import MainMode
from sim_bridge.experiment import load_experiment, run_experiment
from sim_bridge.harness import Client, Pilot, VehicleProcess, free_udp_port, odom_paper

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def _fly_setpoint_experiment(tmp_path, periods, noise=None, seed=1, experiment="setpoint"):
    """A paper experiment over MAVLink: this test is the companion (position loop, eq. (3)-(6)).

    The vehicle gets the experiment's physics (perturbation, disturbance, noise) and attitude loop through its
    config file.
    """
    cfg = load_experiment(experiment)
    T = cfg.control.T
    vcfg = tmp_path / f"vehicle-{experiment}-{seed}-{periods}.yaml"
    cond = {k: to_mapping(getattr(cfg.conditions, k)) for k in ("perturbation", "disturbance", "noise")}
    if noise is not None:
        cond["noise"] = {"position_power": noise[0], "attitude_power": noise[1]}
    phys = {"conditions": cond,
            "attitude": to_mapping(cfg.control.attitude),   # the experiment's readings (eq. (28) fed y, Euler ESO)
            "lockstep_timeout": 10.0}   # a loaded CI host must not make the vehicle give up on this test
    vcfg.write_text(yaml.safe_dump(phys))
    po, pg = free_udp_port(), free_udp_port()
    c, g = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "paper", "--lockstep", "--config", vcfg, "--seed", seed,
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        assert c.wait("HEARTBEAT", 5) is not None
        hover = c.param_get("MPC_THR_HOVER").param_value
        assert c.set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000).result == ACCEPTED
        p = Pilot(c)
        level = lambda m: (0.0, 0.0, 1.0, hover)
        p.fly(level, periods=30)
        assert p.set_mode(level, MainMode.OFFBOARD).result == ACCEPTED    # keep answering while waiting for the ACK
        ack = p.arm(level)
        assert ack.result == ACCEPTED and c.conn.mav.total_receive_errors == 0
        # The first ODOMETRY after the arm ACK is the first armed period: the configured initial state at rest
        # (the state is reset, so ODOMETRY.reset_counter steps).
        pos = PositionController(cfg.control.position, T)
        pos.reset(*cfg.conditions.initial_position)
        rows = []
        state = {"k": 0, "near": None}

        def answer(m):
            x, y, z, phi, th, psi = odom_paper(m, near=state["near"])
            state["near"] = (phi, th, psi)
            k = state["k"]
            rx, ry, rz, rpsi = reference_at(cfg.spec.reference, k * T)
            rows.append((m.time_usec, m.reset_counter, m.x, m.y, m.z, *m.q, rx, ry, rz, rpsi, x, y, z, psi))
            U1, phi_d, theta_d = pos.step((rx, ry, rz), (x, y, z, psi))
            state["k"] = k + 1
            # As the companion does: the normalized thrust within the wire's [-1, 1] (the set-point's first GPC move
            # asks 1.5, which the vehicle would refuse).
            return phi_d, theta_d, rpsi, min(max(frames.thrust_to_normalized(U1, hover), -1.0), 1.0)

        p.fly(answer, periods=periods, wall_timeout=60)
        texts = [m.text for m in p.of_type("STATUSTEXT") if m.text.startswith("Rejected")]
        return rows, texts, p
    finally:
        vp.stop()
        c.close()
        g.close()


def _iae(rows, T):
    iae = [0.0, 0.0, 0.0, 0.0]
    for r in rows:
        rx, ry, rz, rpsi, x, y, z, psi = r[9:17]
        for i, (a, b) in enumerate(((rx, x), (ry, y), (rz, z), (rpsi, psi))):
            iae[i] += abs(a - b) * T
    return dict(zip(("x", "y", "z", "psi"), iae))


def test_noise_free_lockstep_run_matches_the_in_process_runner(tmp_path):
    cfg = load_experiment("setpoint")
    n = int(round(cfg.spec.duration / cfg.control.T))
    rows, rejected, _ = _fly_setpoint_experiment(tmp_path, n)
    assert len(rows) == n and not rejected
    assert rows[0][1] == 1                                     # reset_counter stepped at arming
    assert (rows[0][2], rows[0][3], rows[0][4]) == (1.0, -1.0, -1.0)   # (1, 1, 1) paper frame, at rest
    assert [r[0] - rows[0][0] for r in rows[:3]] == [0, 5000, 10000]
    ref = run_experiment(cfg, "adrc-gpc").iae
    got = _iae(rows, cfg.control.T)
    for axis in ("x", "y", "z", "psi"):
        assert got[axis] == pytest.approx(ref[axis], rel=1e-3), axis


def test_noisy_disturbed_lockstep_run_matches_the_in_process_runner(tmp_path):
    """Table 3 conditions (perturbation, eq. (50) disturbance, noise): the first flight draws the same noise."""
    cfg = load_experiment("disturbance")
    n = int(round(cfg.spec.duration / cfg.control.T))
    rows, rejected, _ = _fly_setpoint_experiment(tmp_path, n, seed=cfg.conditions.seed, experiment="disturbance")
    assert len(rows) == n and not rejected
    run = run_experiment(cfg, "adrc-gpc")
    # ODOMETRY carries the noisy estimate: compare it with the in-process measurements, sample by sample ...
    meas = np.array([r[13:17] for r in rows])
    assert np.abs(meas - run.measured[:, [0, 1, 2, 5]]).max() < 1e-4
    # ... and the IAE of eq. (49) on those measurements.
    ref = iae(cfg.control.T, run.reference, run.measured[:, [0, 1, 2, 5]])
    got = _iae(rows, cfg.control.T)
    for axis in ("x", "y", "z", "psi"):
        assert got[axis] == pytest.approx(ref[axis], rel=1e-3), axis


def test_two_runs_with_one_seed_are_identical_bit_for_bit(tmp_path):
    a, _, _ = _fly_setpoint_experiment(tmp_path, 300, noise=(5e-8, 1e-7), seed=5)
    b, _, _ = _fly_setpoint_experiment(tmp_path, 300, noise=(5e-8, 1e-7), seed=5)
    c, _, _ = _fly_setpoint_experiment(tmp_path, 300, noise=(5e-8, 1e-7), seed=6)
    assert len(a) == len(b) == 300

    def flight(rows):   # time from the first armed period: the wall-paced wait before arming is not part of it
        return [(r[0] - rows[0][0],) + r[1:] for r in rows]

    assert flight(a) == flight(b)
    assert flight(a) != flight(c)                            # the seed matters


@pytest.fixture
def freewheeling(tmp_path):
    """A realistic lockstep vehicle that times out after 0.2 s and then free-runs at 4x, locked by a Pilot."""
    vcfg = tmp_path / "v.yaml"
    vcfg.write_text("lockstep_timeout: 0.2\nfreewheel_speed: 4.0\n")
    po, pg = free_udp_port(), free_udp_port()
    c, g = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "realistic", "--lockstep", "--config", vcfg,
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        assert c.wait("HEARTBEAT", 5) is not None
        assert c.set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000).result == ACCEPTED
        p = Pilot(c)
        p.fly(lambda m: (0.0, 0.0, 0.0, 0.0), periods=20)    # locks
        yield c, p
    finally:
        vp.stop()
        c.close()
        g.close()


def test_unlocked_vehicle_freewheels_on_simulation_time(freewheeling):
    """Nobody answers: after the lockstep timeout the vehicle keeps its clock going, paced by the wall clock."""
    _, p = freewheeling
    t_locked = p.odom.time_usec
    t0 = time.monotonic()
    p.fly(lambda m: None,                                 # stop answering
          until=lambda m: m.get_type() == "ODOMETRY" and m.time_usec - t_locked >= 1_000_000)
    wall = time.monotonic() - t0
    sim = (p.odom.time_usec - t_locked) / 1e6
    assert sim == pytest.approx(1.0, abs=0.02)
    assert 0.2 < wall < 0.2 + 1.0 / 4.0 * 2.5             # one timeout, then about 4x real time
    # While it waited, the unanswered ODOMETRY went out again every few ms (loss recovery).
    assert p.repeats >= 10


def test_an_answer_to_an_old_state_is_refused_and_does_not_lock(freewheeling):
    """A backlog a stalled sender replays: an answer to a state older than COM_OF_LOSS_T (1 s) is refused
    with a STATUSTEXT and counted, and it does not lock a free-running vehicle again."""
    c, p = freewheeling
    old = p.odom.time_usec // 1000
    p.fly(lambda m: None,                                 # stalls: the vehicle times out and free-runs
          until=lambda m: m.get_type() == "ODOMETRY" and m.time_usec // 1000 - old >= 1500)
    c.setpoint(old, 0.0, 0.0, 0.0, 0.0)                   # the stalled sender's backlog
    assert c.wait("STATUSTEXT", 3, lambda m: "stale: answers the state of" in m.text) is not None
    t0, repeats = p.odom.time_usec, p.repeats
    p.fly(lambda m: None, until=lambda m: m.get_type() == "ODOMETRY" and m.time_usec - t0 >= 400_000)
    assert p.repeats == repeats                           # still free-running: no state waits for an answer
