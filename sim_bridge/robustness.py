"""Robustness over a set of vehicles: seeded draws of m, kf and J flown one by one in this process.

Each draw perturbs the true vehicle (Table 1's m, kf, J_x, J_y, J_z, each uniform within +-``spread``,
drawn from one seeded generator, :class:`sim_bridge.dynamics.Perturbation`) and flies the mission as
``launch`` would plan it (:func:`sim_bridge.launch.plan.plan_from_args`), in process
(:func:`sim_bridge.inprocess.fly_mission`).  A draw is *stable* when the flight was not ended by
divergence, ground contact in the air or a land timeout and the vehicle landed (or completed); it is
*completed* when every acceptance criterion of every segment passed.

    python -m sim_bridge.robustness --mission realistic-setpoint --draws 200 --seed 2026 [--controller all]

prints the stable and completed fractions and the IAE per axis at p50 / p95 / max for each controller.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass

import numpy as np

from companion.metrics import AXES
from sim_bridge.dynamics import Perturbation

__all__ = ["DrawResult", "perturbations", "fly_draws", "summarize", "main"]

PERTURBED = ("m", "kf", "Jx", "Jy", "Jz")


@dataclass(frozen=True)
class DrawResult:
    index: int
    perturbation: Perturbation
    event: str | None
    stable: bool
    completed: bool
    failure: str
    iae: tuple[float, float, float, float]      # x, y, z, psi over the whole flight


def perturbations(n: int, spread: float, seed: int) -> list[Perturbation]:
    """``n`` draws of (m, kf, J_x, J_y, J_z), each uniform in [-spread, spread] (relative), seeded."""
    rng = np.random.default_rng(seed)
    values = rng.uniform(-spread, spread, size=(n, len(PERTURBED)))
    return [Perturbation(**dict(zip(PERTURBED, map(float, row)))) for row in values]


def _plan(mission: str, controller: str | None, profile: str | None):
    from sim_bridge.launch import add_arguments, plan_from_args
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    argv = ["--mission", mission] + (["--controller", controller] if controller else []) + \
        (["--profile", profile] if profile else [])
    return plan_from_args(parser.parse_args(argv))


def fly_draws(mission: str, draws: list[Perturbation], controller: str | None = None, profile: str | None = None,
              progress=None) -> list[DrawResult]:
    """Fly ``mission`` once per draw (the vehicle's perturbation replaced by the draw's)."""
    from sim_bridge.inprocess import fly_mission
    plan = _plan(mission, controller, profile)
    out = []
    for i, p in enumerate(draws):
        vehicle = dataclasses.replace(plan.vehicle, conditions=dataclasses.replace(plan.vehicle.conditions,
                                                                                   perturbation=p))
        f = fly_mission(plan.flight, vehicle, max_time=plan.flight_time + 30.0)
        iae = f.control.metrics()["iae"]
        failure = f.control.failure()
        stable = f.event in ("landed", "complete") and not any(
            key in failure for key in ("max_error", "clearance", "diverged"))
        out.append(DrawResult(i, p, f.event, stable, f.completed, failure, tuple(float(iae[a]) for a in AXES)))
        if progress:
            progress(i + 1, len(draws))
    return out


def summarize(results: list[DrawResult]) -> dict:
    """Stable and completed fractions, IAE per axis at p50 / p95 / max (over the stable draws)."""
    n = len(results)
    stable = [r for r in results if r.stable]
    iae = np.array([r.iae for r in stable]) if stable else np.full((1, len(AXES)), np.nan)
    return {"draws": n, "stable": len(stable) / n if n else 0.0,
            "completed": sum(r.completed for r in results) / n if n else 0.0,
            "iae": {a: {"p50": float(np.percentile(iae[:, k], 50)), "p95": float(np.percentile(iae[:, k], 95)),
                        "max": float(np.max(iae[:, k]))} for k, a in enumerate(AXES)},
            "unstable": [{"draw": r.index, "failure": r.failure, "event": r.event,
                          **{k: getattr(r.perturbation, k) for k in PERTURBED}} for r in results if not r.stable]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_bridge.robustness", description=__doc__.splitlines()[0])
    p.add_argument("--mission", default="realistic-setpoint")
    p.add_argument("--controller", default="all", help="adrc-gpc | adrc | pid | all")
    p.add_argument("--profile", default=None, help="default: the mission's")
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--spread", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=2026)
    args = p.parse_args(argv)
    if args.draws < 1 or not 0 <= args.spread < 1:
        p.error("--draws must be >= 1 and --spread in [0, 1)")
    laws = ("adrc-gpc", "adrc", "pid") if args.controller == "all" else (args.controller,)
    draws = perturbations(args.draws, args.spread, args.seed)
    print(f"{args.mission}: {args.draws} draws of m, kf, J within +-{args.spread:g}, seed {args.seed}")
    print(f"{'controller':<10} {'stable':>7} {'complete':>8}  " + "  ".join(f"{'IAE ' + a + ' p50/p95/max':>24}"
                                                                       for a in AXES))
    for law in laws:
        def progress(i, n):
            if sys.stderr.isatty():
                print(f"\r{law}: {i}/{n}", end="" if i < n else "\n", file=sys.stderr)
        s = summarize(fly_draws(args.mission, draws, law, args.profile, progress))
        cells = "  ".join(f"{s['iae'][a]['p50']:7.3f}/{s['iae'][a]['p95']:7.3f}/{s['iae'][a]['max']:8.3f}"
                          for a in AXES)
        print(f"{law:<10} {s['stable']:7.1%} {s['completed']:8.1%}  {cells}")
        for u in s["unstable"][:5]:
            print(f"   unstable draw {u['draw']}: {u['event']} {u['failure'][:80]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
