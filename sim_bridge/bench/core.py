"""The ``core`` benchmark suite: the in-process experiment, the physics and both loops per control period."""
from __future__ import annotations

from companion.control.cascade import AttitudeController, PositionController
from sim_bridge.bench import median_time
from sim_bridge.dynamics import QuadrotorDynamics
from sim_bridge.experiment import load_experiment, run_experiment

__all__ = ["bench_core"]


def bench_core(repeat: int = 15) -> dict:
    exp = load_experiment("setpoint")
    cfg = exp.control
    run_experiment(exp, "adrc-gpc")  # designs the GPC laws once (cached)
    wall = median_time(lambda: run_experiment(exp, "adrc-gpc"), repeat)
    periods = int(round(exp.spec.duration / cfg.T))

    dyn = QuadrotorDynamics(exp.conditions.vehicle, physics_dt=exp.conditions.physics_dt)
    dyn.reset((1.0, 1.0, 1.0), (0.05, -0.05, 0.3))

    def physics():
        for _ in range(200):
            dyn.advance((9.8, 0.1, -0.1, 0.05), cfg.T)

    pos = PositionController(cfg.position, cfg.T)
    att = AttitudeController(cfg.attitude, cfg.T)
    pos.reset(1.0, 1.0, 1.0)
    att.reset(0.0, 0.0, 0.0)

    def control():
        for _ in range(200):
            _, p, t = pos.step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 0.0))
            att.step((p, t, 1.0), (0.0, 0.0, 0.0))

    # The same with gpc.preview (a mission's default): the position law takes the reference over its horizon,
    # one fixed-order product of the (3, N) window with the preview gains per period, a smooth window's (the
    # window given here; the companion's ring that fills it is not in this figure).
    from dataclasses import replace
    import numpy as np
    pos_pv = PositionController(replace(cfg.position, gpc=replace(cfg.position.gpc, preview=True)), cfg.T)
    att_pv = AttitudeController(cfg.attitude, cfg.T)
    pos_pv.reset(1.0, 1.0, 1.0)
    att_pv.reset(0.0, 0.0, 0.0)
    ahead = np.zeros((3, pos_pv.horizon))

    def control_preview():
        for _ in range(200):
            _, p, t = pos_pv.step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 0.0), ahead=ahead)
            att_pv.step((p, t, 1.0), (0.0, 0.0, 0.0))

    per_phys = median_time(physics, repeat) / 200
    per_ctrl = median_time(control, repeat) / 200
    per_preview = median_time(control_preview, repeat) / 200
    limited = {kind: median_time(_limited_loops(cfg, kind), max(repeat, 10)) / 200 * 1e6 for kind in ("none", "qp")}
    per_x500 = median_time(_x500_periods(cfg.T), repeat) / 200
    return {
        "setpoint_adrc_gpc_10s": {"median_s": wall, "realtime_factor": exp.spec.duration / wall,
                                  "target_s": 0.050, "meets_target": wall <= 0.050},
        "physics_per_period_us": per_phys * 1e6,
        "control_both_loops_per_period_us": per_ctrl * 1e6,
        "control_both_loops_preview_per_period_us": per_preview * 1e6,
        "preview_horizon": pos_pv.horizon,
        # A 1 m step under a realistic airframe's limits (thrust 0..2 g, tilt 0.2 rad): clamping with the
        # realized input fed back, and the constrained GPC (gpc.constraints: qp); the first 2000 periods.
        "control_both_loops_limited_per_period_us": limited["none"],
        "control_both_loops_limited_qp_per_period_us": limited["qp"],
        # The x500 profile's period: PX4's attitude and rate loops and the allocator at 1 kHz on the rigid body
        # with first-order rotors (sim_bridge.rotorcraft), hovering with a small tilt set-point.
        "x500_inner_loops_and_physics_per_period_us": per_x500 * 1e6,
        "periods": periods,
        "repeat": repeat,
    }


def _x500_periods(T: float, periods: int = 200):
    from companion.airframe import load_airframe
    from companion.control.px4 import InnerLoops, Px4InnerParams
    from mavlink_defs import frames
    from sim_bridge.rotorcraft import RotorcraftDynamics, fly_inner_loops
    a = load_airframe("x500")
    dyn = RotorcraftDynamics(a, 9.8, 0.001)
    dyn.reset((0.0, 0.0, 10.0))
    loops = InnerLoops(Px4InnerParams(), a.allocator_effectiveness, 1000.0)
    loops.reset()
    q = frames.euler_to_quaternion(0.05, -0.03, 0.2)
    h = a.hover_throttle(9.8)

    def run():
        for _ in range(periods):
            fly_inner_loops(dyn, loops, q, h, T)
    return run


def _limited_loops(cfg, constraints: str, periods: int = 200):
    """``periods`` of both loops flying a 1 m step in x, y, z under a realistic airframe's limits (thrust
    0..2 g, tilt 0.2 rad), with the position GPC clamped (realized input fed back) or constrained (QP).
    The attitude is taken as tracked (the loops' cost, not the physics, is measured): the position state
    integrates the realized virtual inputs of eq. (3)."""
    import math
    from dataclasses import replace

    from companion.control.cascade import ThrustLimits, virtual_inputs
    pos_params = replace(cfg.position, gpc=replace(cfg.position.gpc, constraints=constraints))
    pos = PositionController(pos_params, cfg.T, limits=ThrustLimits(0.0, 2 * 9.8, 0.2), exact_inversion=True)
    att = AttitudeController(cfg.attitude, cfg.T)
    T, g = cfg.T, pos.g
    state = {"p": [0.0, 0.0, 2.0], "v": [0.0, 0.0, 0.0], "k": 0}

    def control():
        p, v = state["p"], state["v"]
        if state["k"] % 2000 == 0:          # a new flight every 10 s of flight: the step again
            pos.reset(0.0, 0.0, 2.0)
            att.reset(0.0, 0.0, 0.0)
            p[:], v[:] = [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]
        for _ in range(periods):
            U1, phi, theta = pos.step((1.0, 1.0, 3.0), (p[0], p[1], p[2], 0.0))
            att.step((phi, theta, 0.0), (phi, theta, 0.0))
            a = virtual_inputs(U1, phi, theta, 0.0)
            for i in range(3):
                v[i] += (a[i] - (g if i == 2 else 0.0)) * T
                p[i] += v[i] * T
        state["k"] += periods
        if not all(math.isfinite(c) for c in p):
            raise RuntimeError("the limited loop diverged")
    return control
