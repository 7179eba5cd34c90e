"""Reproduce Tables 2-4 of the paper in-process (set-point, disturbance rejection, circle).

Flies each experiment of ``companion/experiments/`` with PID, ADRC and
ADRC-GPC through :func:`sim_bridge.experiment.run_experiment` and prints our
IAE (eq. (49)) beside the paper's.  An experiment with measurement noise
(Section V-B) is flown over K seeds (``--seeds``, default 20: seeds S, S+1,
..., S+K-1 with S the experiment's seed or ``--seed``); each cell is the mean
and the sample standard deviation (n - 1) over them, with whether the paper's
figure lies within mean +- 2 sd.  A noise-free experiment flies once (every
seed flies the same run): its sd is 0.  ``--seed S`` alone flies one seed.
Runs are spread over a process pool (``--jobs``); each run seeds its own
noise, so the figures do not depend on the number of processes.

``--wire`` flies each run as a lockstep ``launch`` of the experiment's mission
does (:class:`sim_bridge.experiment.Wire`: the companion's start at the first
measured state, float32 fields, the thrust range), so that ``launch`` and
``reproduce --wire`` give the same IAE for the same seed.

The run folder has one CSV per experiment and controller (the first seed's
run), PNG figures (analogues of Fig. 13-19) and ``results.json`` (the object
``--json`` prints): ``tables.<n>.<controller>.<axis>`` is ``{"ours": mean,
"sd": sd, "paper": p, "seeds": K, "in_2sd": bool, "rel_error": (mean - p) / p,
"diverged": runs, "median", "min", "max"}`` (the spread is heavy-tailed: a
seed that tilts the vehicle near pi/2 makes eq. (4) ask for a huge U1);
``in_2sd`` and ``sd`` are null for one run of a noisy experiment.  ``experiments.<n>`` names the experiment and its ``seeds``.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from companion.config import load_overrides
from companion.control.params import ControllerParams
from companion.control.schema import Overrides
from companion.metrics import AXES, LABELS
from companion.runfolder import dumps, make_run_dir, write_csv, write_json
from sim_bridge.experiment import Experiment, Wire, load_experiment, paper_wire, run_experiment
from sim_bridge.paper import EXPERIMENT_OF_TABLE, PAPER_IAE

__all__ = ["add_arguments", "run", "load_configs", "reproduce_tables", "format_table", "DEFAULT_SEEDS",
           "is_noisy", "seed_list", "cell_stats", "default_jobs"]

DEFAULT_SEEDS = 20       # seeds per noisy experiment
PM = "\u00b1"


def default_jobs() -> int:
    """The CPUs this process may run on: the default size of the process pool."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:      # not on Linux
        return os.cpu_count() or 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--table", type=int, choices=(2, 3, 4), action="append",
                   help="reproduce only this table (repeatable; default: all three)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout instead of the tables")
    p.add_argument("--experiment", action="append", metavar="FILE.yaml",
                   help="fly this experiment file instead (repeatable); compared with the paper's table named by "
                        "its paper_table key")
    p.add_argument("--params", metavar="PARAMS.yaml", help="controller parameter file (e.g. from 'tune auto')")
    p.add_argument("--seed", type=int, help="first seed (default: each experiment's); alone: fly this seed only")
    p.add_argument("--seeds", type=int, metavar="K",
                   help=f"seeds per experiment with measurement noise: S, S+1, ..., S+K-1, each cell the mean and "
                        f"sd over them (default {DEFAULT_SEEDS}; 1 with --seed)")
    p.add_argument("--wire", action="store_true",
                   help="fly as a lockstep launch does: the companion's start at the first measured state, "
                        "float32 ODOMETRY and SET_ATTITUDE_TARGET fields, the normalized thrust in [-1, 1]")
    p.add_argument("--jobs", type=int, metavar="N", help="processes for the runs (default: the CPUs available)")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folder (default: ./runs)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def _rel(ours: float, paper: float) -> float:
    return (ours - paper) / paper if paper and math.isfinite(paper) and math.isfinite(ours) else math.nan


def load_configs(tables=(2, 3, 4), experiments=(), params: Overrides | None = None,
                 seed: int | None = None) -> list[Experiment]:
    """Validated experiments: the shipped ones behind ``tables``, or the given files; ``params`` (a partial
    controller parameter file) applied over each experiment's own parameters."""
    names = list(experiments) or [EXPERIMENT_OF_TABLE[t] for t in tables]
    exps = [load_experiment(n, params) for n in names]
    return [e.with_seed(seed) if seed is not None else e for e in exps]


def is_noisy(exp: Experiment) -> bool:
    """Whether the experiment has measurement noise: only then does the seed change the run."""
    n = exp.conditions.noise
    return n.position_power > 0 or n.attitude_power > 0


def seed_list(exp: Experiment, seeds: int | None = None) -> list[int]:
    """The seeds a cell is taken over: the experiment's seed S, S+1, ..., S+K-1 (K = ``seeds``, default
    :data:`DEFAULT_SEEDS`); S alone for a noise-free experiment."""
    s = exp.conditions.seed
    k = DEFAULT_SEEDS if seeds is None else int(seeds)
    return list(range(s, s + (k if is_noisy(exp) else 1)))


def cell_stats(values, paper: float, noisy: bool = True) -> dict:
    """One table cell from the IAE of each seed: mean, sample sd, the paper's figure and whether it lies
    within mean +- 2 sd.  A diverged run (IAE inf) makes the mean inf and the sd undefined; one run of a
    noisy experiment has no sd (null); a noise-free experiment's sd is 0."""
    values = [float(v) for v in values]
    k = len(values)
    diverged = sum(not math.isfinite(v) for v in values)
    if diverged:
        mean, sd = math.inf, math.nan
    else:
        mean = math.fsum(values) / k
        sd = statistics.stdev(values) if k > 1 else (math.nan if noisy else 0.0)
    known = math.isfinite(sd) and math.isfinite(paper)
    return {"ours": mean, "sd": sd, "paper": paper, "seeds": k,
            "in_2sd": (abs(paper - mean) <= 2 * sd) if known else None,
            "rel_error": _rel(mean, paper), "diverged": diverged,
            "median": statistics.median(values), "min": min(values), "max": max(values)}


def _fly(task):
    """One run in a worker: (experiment, controller, seed, wire, whole run wanted) -> the run or its IAE."""
    exp, kind, seed, wire, full = task
    r = run_experiment(exp, kind, seed=seed, wire=wire)
    return r if full else r.iae


def _fly_all(tasks: list, jobs: int, tick=None) -> list:
    """The results of ``tasks`` in their order, on ``jobs`` processes; ``tick(done, total)`` after each."""
    total = len(tasks)
    if jobs <= 1 or total <= 1:
        out = []
        for t in tasks:
            out.append(_fly(t))
            if tick:
                tick(len(out), total)
        return out
    with ProcessPoolExecutor(max_workers=min(jobs, total)) as pool:
        futures = [pool.submit(_fly, t) for t in tasks]
        for done, _ in enumerate(as_completed(futures), 1):
            if tick:
                tick(done, total)
        return [f.result() for f in futures]


def reproduce_tables(cfgs: list[Experiment], run_dir: pathlib.Path | None = None, plots: bool = True,
                     progress=None, seeds: int | None = None, wire: Wire | None = None, jobs: int = 1,
                     tick=None) -> dict:
    """Fly every configuration with each of its controllers over its seeds (:func:`seed_list`); return the
    JSON-shaped result.  ``wire``: fly as a lockstep launch (:class:`sim_bridge.experiment.Wire`).
    ``progress(text)`` gets a line per experiment, ``tick(done, total)`` a call per run.

    A configuration's ``paper_table`` selects the paper column; without one the key is its name.
    """
    t0 = time.perf_counter()
    plan = [(exp, seed_list(exp, seeds)) for exp in cfgs]
    tasks = [(exp, kind, s, wire, run_dir is not None and i == 0)
             for exp, ss in plan for kind in exp.spec.controllers for i, s in enumerate(ss)]
    results = iter(_fly_all(tasks, jobs, tick))
    out = {"tables": {}, "experiments": {},
           "wire": None if wire is None else {"hover": wire.hover, "thrust_range": list(wire.thrust_range)}}
    for exp, ss in plan:
        cfg = exp.spec
        table = cfg.paper_table
        key = str(table) if table is not None else cfg.name
        runs, cells = [], {}
        for kind in cfg.controllers:
            got = [next(results) for _ in ss]
            if run_dir is not None:
                first = got[0]
                got[0] = first.iae
                runs.append(first)
                names, data = first.columns()
                write_csv(run_dir / f"{cfg.name}_{kind}.csv", names, data)
            paper = PAPER_IAE.get(table, {}).get(LABELS[kind], {})
            cells[LABELS[kind]] = {a: cell_stats([g[a] for g in got], paper.get(a, math.nan), is_noisy(exp))
                                   for a in AXES}
        out["tables"][key] = cells
        out["experiments"][key] = {"name": cfg.name, "duration": cfg.duration, "seed": ss[0], "seeds": ss,
                                   "noisy": is_noisy(exp), "description": cfg.description}
        if progress:
            what = f"{len(ss)} seeds ({ss[0]}-{ss[-1]})" if len(ss) > 1 else f"seed {ss[0]}"
            progress(f"{key} ({cfg.name}): {', '.join(LABELS[k] for k in cfg.controllers)}, {what}")
        if run_dir is not None and plots:
            from companion.plots import PlotsUnavailable
            try:
                plot_experiment(runs, run_dir, cfg.name)
            except PlotsUnavailable as exc:
                if progress:
                    progress(f"figures skipped: {exc}")
                plots = False
    if progress:
        n, procs = len(tasks), min(max(jobs, 1), len(tasks))
        progress(f"{n} runs in {time.perf_counter() - t0:.1f} s on {procs} process{'es' if procs > 1 else ''}"
                 f"{' over the modelled wire' if wire else ''}")
    return out


def _num(v: float | None, width: int = 7) -> str:
    if v is None or math.isnan(v):
        return "-".rjust(width)
    return f"{v:{width}.4f}" if math.isfinite(v) else "inf".rjust(width)


def _cell_text(cell: dict) -> str:
    ours = _num(cell["ours"]) if cell["diverged"] == 0 else f"{'diverged':>7s}"
    err = cell["rel_error"]
    errs = f"{100 * err:+6.1f}%" if math.isfinite(err) else "    n/a"
    mark = {True: "yes", False: "no", None: "-"}[cell["in_2sd"]]
    return f"{ours} {PM}{_num(cell['sd'])} {_num(cell['paper'])} {errs} {mark:>3s} "


def format_table(table: str, cells: dict) -> str:
    ctrls = list(cells)
    k = max(cells[c][a]["seeds"] for c in ctrls for a in AXES)
    title = f"{'Table ' + table if table.isdigit() else table} (IAE)"
    sub_head = f"{'mean':>7s} {PM + ' sd':>8s} {'paper':>7s} {'err':>7s} {'2sd':>3s} "
    width = len(sub_head)
    head = title.ljust(19) + "".join(f"| {c:^{width}s}" for c in ctrls)
    sub = f"{f'{k} seed' + ('s' if k > 1 else ''):>19s}" + "".join(f"| {sub_head}" for _ in ctrls)
    lines = [head, sub, "-" * len(sub)]
    for a in AXES:
        lines.append(f"{a:>19s}" + "".join(f"| {_cell_text(cells[c][a])}" for c in ctrls))
    return "\n".join(lines)


def _terminal_tick(stream):
    """A one-line run counter, redrawn in place (for a terminal)."""
    t0 = time.perf_counter()

    def tick(done: int, total: int) -> None:
        end = "\n" if done == total else ""
        stream.write(f"\rreproduce: {done}/{total} runs, {time.perf_counter() - t0:.1f} s{end}")
        stream.flush()
    return tick


def run(args) -> int:
    from companion.cli import UsageError
    params = load_overrides(ControllerParams, args.params) if args.params else None
    tables = tuple(dict.fromkeys(args.table)) if args.table else (2, 3, 4)
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: value {args.seed} out of range; allowed >= 0")
    for flag, v in (("--seeds", args.seeds), ("--jobs", args.jobs)):
        if v is not None and v < 1:
            raise UsageError(f"{flag}: value {v} out of range; allowed >= 1")
    seeds = args.seeds if args.seeds is not None else (1 if args.seed is not None else None)
    cfgs = load_configs(tables, args.experiment or (), params, args.seed)  # all input checked before any write
    wire = paper_wire() if args.wire else None
    run_dir = make_run_dir(args.out, "reproduce")

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    tick = _terminal_tick(sys.stderr) if sys.stderr.isatty() else None
    result = reproduce_tables(cfgs, run_dir, plots=not args.no_plots, progress=progress, seeds=seeds, wire=wire,
                              jobs=args.jobs or default_jobs(), tick=tick)
    result["run_dir"] = str(run_dir)
    write_json(run_dir / "results.json", result)
    if args.json:
        print(dumps(result))
    else:
        for t, cells in result["tables"].items():
            print(format_table(t, cells))
            print()
        print("mean \u00b1 sd: over the seeds (sample sd); a noise-free experiment flies once (sd 0).  "
              "err = (mean - paper) / paper.\n2sd: the paper's figure lies within mean \u00b1 2 sd."
              f"{'  Flown over the modelled wire (--wire).' if wire else ''}  Run folder: {run_dir}")
    return 0


def plot_experiment(runs, out_dir: pathlib.Path, name: str) -> list[pathlib.Path]:
    """Analogues of the paper's Fig. 13-19 for one experiment: position loops, attitude loops, 3D path."""
    from companion.plots import pyplot, save_figure
    plt = pyplot()
    out_dir = pathlib.Path(out_dir)
    written = []
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, ("x (m)", "y (m)", "z (m)"))):
        ax.plot(runs[0].t, runs[0].reference[:, i], "k--", lw=1.2, label="reference")
        for r in runs:
            ax.plot(r.t, r.state[:, i], lw=1.0, label=r.label)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    written.append(save_figure(fig, out_dir / f"{name}_position.png", f"{name}: position loops (paper frame, z up)"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, ("phi (rad)", "theta (rad)", "psi (rad)"))):
        for r in runs:
            line, = ax.plot(r.t, r.state[:, 3 + i], lw=1.0, label=r.label)
            if i < 2:
                ax.plot(r.t, r.command[:, 4 + i], ":", lw=0.8, color=line.get_color())
        if i == 2:
            ax.plot(runs[0].t, runs[0].reference[:, 3], "k--", lw=1.2, label="reference")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)  (dotted: desired roll/pitch from eq. (5)-(6))")
    written.append(save_figure(fig, out_dir / f"{name}_attitude.png", f"{name}: attitude loops"))

    if runs[0].experiment.spec.reference.kind == "circle":
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
        ax.plot(runs[0].reference[:, 0], runs[0].reference[:, 1], runs[0].reference[:, 2], "k--", lw=1.2,
                label="reference")
        for r in runs:
            ax.plot(r.state[:, 0], r.state[:, 1], r.state[:, 2], lw=1.0, label=r.label)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(fontsize=8)
        written.append(save_figure(fig, out_dir / f"{name}_3d.png", f"{name}: 3D trajectory"))
    return written
