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

    per_phys = median_time(physics, repeat) / 200
    per_ctrl = median_time(control, repeat) / 200
    return {
        "setpoint_adrc_gpc_10s": {"median_s": wall, "realtime_factor": exp.spec.duration / wall,
                                  "target_s": 0.050, "meets_target": wall <= 0.050},
        "physics_per_period_us": per_phys * 1e6,
        "control_both_loops_per_period_us": per_ctrl * 1e6,
        "periods": periods,
        "repeat": repeat,
    }
