"""Drawn vehicles: the draws of m, kf and J, and whole missions flown once per draw (``montecarlo --mission``).

Each draw perturbs the true vehicle (Table 1's m, kf, J_x, J_y, J_z, each uniform within +-``spread``,
drawn from one seeded generator, :class:`sim_bridge.dynamics.Perturbation`).  :func:`fly_mission_draws`
flies a mission once per draw as ``launch`` plans and flies it (:func:`sim_bridge.launch.plan.plan_from_args`;
in process, :func:`sim_bridge.inprocess.fly_mission`: the vehicle and the companion's control step with
every message packed and parsed, MPC_THR_HOVER read as float32), draw i measuring with noise seed
``[seed, i]`` as a batch vehicle does, and judges each flight as :func:`sim_bridge.batch.verdict` judges a
batch run, on the vehicle's true state over the mission's experiment segment (the whole flight when it has
none): *diverged* when the flight did not run to its end (the companion ended it: max_error, no command;
or the vehicle left OFFBOARD), *stable* and *settled* over the segment's final window.  *completed* is the
mission's own verdict: every acceptance criterion passed.  ``adrc-sitl montecarlo --mission NAME`` reports
them beside the batch's verdicts of the same draws.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys

import numpy as np

from sim_bridge.dynamics import Perturbation

__all__ = ["PERTURBED", "perturbations", "fly_mission_draws", "main"]

PERTURBED = ("m", "kf", "Jx", "Jy", "Jz")
_EVENTS_RUN_TO_THE_END = ("complete", "landed")


def perturbations(n: int, spread: float, seed: int) -> list[Perturbation]:
    """``n`` draws of (m, kf, J_x, J_y, J_z), each uniform in [-spread, spread] (relative), seeded."""
    rng = np.random.default_rng(seed)
    values = rng.uniform(-spread, spread, size=(n, len(PERTURBED)))
    return [Perturbation(**dict(zip(PERTURBED, map(float, row)))) for row in values]


@functools.lru_cache(maxsize=8)
def mission_plan(mission: str, controller: str | None, profile: str | None):
    """The run plan ``adrc-sitl launch --mission MISSION [--controller] [--profile]`` makes (ValueError or
    UsageError on a bad name)."""
    from sim_bridge.launch import add_arguments, plan_from_args
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    argv = ["--mission", mission] + (["--controller", controller] if controller else []) + \
        (["--profile", profile] if profile else [])
    return plan_from_args(parser.parse_args(argv))


def _judged_segment(plan) -> int | None:
    """Index of the mission's experiment segment, None when it has none (the whole flight is judged)."""
    from companion.mission import ExperimentSegment
    for i, seg in enumerate(plan.flight.mission.segments):
        if isinstance(seg, ExperimentSegment):
            return i
    return None


def _judge(flight, segment: int | None, T: float, window_periods: int, ground: bool):
    """(iae (4,), window_peak (4,), periods, diverged, on_ground, final_state (12,)) of one flight."""
    truth = dict(flight.truth)
    rows = [r for r in flight.control.rows if segment is None or r[2] == segment]
    pairs = [(r[3:7], truth[r[1]]) for r in rows if r[1] in truth]
    diverged = flight.event not in _EVENTS_RUN_TO_THE_END
    if not pairs:
        return np.full(4, math.inf), np.full(4, math.inf), 0, True, False, np.full(12, math.nan)
    ref = np.array([p[0] for p in pairs], float)
    state = np.array([p[1] for p in pairs], float)
    err = np.abs(ref - state[:, [0, 1, 2, 5]])
    on_ground = bool(ground and np.any(state[:, 2] <= 0.0))
    if diverged:
        iae = peak = np.full(4, math.inf)
    else:
        iae = err.sum(axis=0) * T
        peak = err[-window_periods:].max(axis=0)
    return iae, peak, len(pairs), diverged, on_ground, state[-1]


def fly_mission_draws(mission: str, controller: str, pa: np.ndarray, seed: int, start: int = 0,
                      profile: str | None = None, criteria=None, progress=None, motor_tau=None):
    """Fly ``mission`` once per vehicle of ``pa`` (7, N) (:func:`sim_bridge.batch.perturbation_array`; vehicle j is
    draw ``start + j``, noise seed ``[seed, start + j]``); a :class:`sim_bridge.batch.BatchResult` with
    ``completed`` set.  ``progress(k, n)`` after each flight; ``motor_tau`` (N,): each vehicle's rotor time-constant
    change (a rotor airframe's, :func:`sim_bridge.rotorcraft.perturbed`)."""
    from sim_bridge.batch import PERTURBATION_FIELDS, BatchResult, Criteria, verdict
    from sim_bridge.inprocess import fly_mission
    criteria = criteria or Criteria()
    plan = mission_plan(mission, controller, profile)
    T = plan.flight.control.T
    window = max(1, int(round(criteria.window / T)))
    segment = _judged_segment(plan)
    ground = bool(plan.vehicle.profile.ground)
    n = pa.shape[1]
    out = {k: [] for k in ("iae", "peak", "periods", "diverged", "on_ground", "final", "completed")}
    for j in range(n):
        p = Perturbation(**{f: float(pa[i, j]) for i, f in enumerate(PERTURBATION_FIELDS)},
                         motor_tau=0.0 if motor_tau is None else float(motor_tau[j]))
        vehicle = dataclasses.replace(plan.vehicle, conditions=dataclasses.replace(plan.vehicle.conditions,
                                                                                   perturbation=p))
        f = fly_mission(plan.flight, vehicle, max_time=plan.flight_time + 30.0, hover_as_read=True,
                        noise_seed=[int(seed), start + j])
        iae, peak, periods, diverged, on_ground, final = _judge(f, segment, T, window, ground)
        for k, v in zip(out, (iae, peak, periods, diverged, on_ground, final, f.completed)):
            out[k].append(v)
        if progress:
            progress(j + 1, n)
    diverged, on_ground, peak = np.array(out["diverged"]), np.array(out["on_ground"]), np.array(out["peak"])
    stable, settled = verdict(criteria, diverged, on_ground, peak)
    return BatchResult(controller, np.array(out["iae"]), np.array(out["final"]), np.array(out["periods"]),
                       diverged, on_ground, peak, stable, settled, completed=np.array(out["completed"]))


def main(argv=None) -> int:
    """The former command line of this module: ``adrc-sitl montecarlo --mission`` flies it now."""
    p = argparse.ArgumentParser(prog="python -m sim_bridge.robustness", description=__doc__.splitlines()[0])
    p.add_argument("--mission", default="realistic-setpoint")
    p.add_argument("--controller", default="all")
    p.add_argument("--profile", default=None)
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--spread", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=2026)
    args = p.parse_args(argv)
    from companion.cli import main as cli
    print("python -m sim_bridge.robustness is adrc-sitl montecarlo --mission now", file=sys.stderr)
    return cli(["montecarlo", "--mission", args.mission, "--controller", args.controller, "--vehicles",
                str(args.draws), "--spread", str(args.spread), "--seed", str(args.seed)]
               + (["--profile", args.profile] if args.profile else []))


if __name__ == "__main__":
    sys.exit(main())
