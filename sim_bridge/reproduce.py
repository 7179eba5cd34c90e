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

Readings (``--reading NAME``, repeatable; ``--readings``: all of
:data:`READINGS`) fly the experiments again under a reading of what the paper
prints ambiguously and print each beside the default, cell by cell, with the
mean |relative error| over the cells (:func:`fit_error`).  A reading is a set
of keys over the experiment file (:class:`Reading`); ``a+b`` combines two.
:func:`differences_markdown` gives the README's "Where we differ from the
paper" from these runs.
"""
from __future__ import annotations

import argparse
import copy
import math
import os
import pathlib
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Mapping

from companion.config import load_mapping, load_overrides
from companion.experiment import experiment_path
from companion.control.params import ControllerParams
from companion.control.schema import Overrides
from companion.metrics import AXES, LABELS
from companion.runfolder import dumps, make_run_dir, write_csv, write_json
from sim_bridge.experiment import Experiment, Wire, experiment_from_mapping, paper_wire, run_experiment
from sim_bridge.paper import EXPERIMENT_OF_TABLE, PAPER_IAE

__all__ = ["add_arguments", "run", "load_configs", "reproduce_tables", "format_table", "DEFAULT_SEEDS",
           "is_noisy", "seed_list", "cell_stats", "default_jobs", "Reading", "READINGS", "reading_named",
           "with_reading", "fit_error", "format_readings", "differences_markdown",
           "README_SEEDS", "DIFFER_START", "DIFFER_END", "readme_differences", "reading_tables"]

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
    p.add_argument("--reading", action="append", metavar="NAME",
                   help="also fly this reading of the paper and print it beside the default, cell by cell "
                        f"(repeatable; a+b combines; one of: {', '.join(READINGS)})")
    p.add_argument("--readings", action="store_true", help="beside the default, fly every named reading")
    p.add_argument("--jobs", type=int, metavar="N", help="processes for the runs (default: the CPUs available)")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folder (default: ./runs)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def _rel(ours: float, paper: float) -> float:
    return (ours - paper) / paper if paper and math.isfinite(paper) and math.isfinite(ours) else math.nan


@dataclass(frozen=True)
class Reading:
    """A reading of what the paper prints ambiguously: keys (dotted paths) set over each experiment file.

    ``controllers`` are the laws it can change (None: all) and ``noisy_only`` whether it changes only runs with
    measurement noise; the other cells are the default's (the same runs), not flown again.
    """

    name: str
    what: str
    keys: Mapping[str, Any] = field(default_factory=dict)
    controllers: frozenset | None = None
    noisy_only: bool = False

    def changes(self, exp: Experiment, kind: str) -> bool:
        """Whether this reading can change ``exp`` flown with ``kind`` (else its cell is the default's)."""
        return ((self.controllers is None or kind in self.controllers)
                and (is_noisy(exp) or not self.noisy_only))

    def __add__(self, other: "Reading") -> "Reading":
        both = None if self.controllers is None or other.controllers is None else self.controllers | other.controllers
        return Reading(f"{self.name}+{other.name}", f"{self.what}; {other.what}", {**self.keys, **other.keys},
                       both, self.noisy_only and other.noisy_only)


DEFAULT_READING = Reading("default", "what we fly: noise per period, GPC on z1, the printed gains, eq. (4) at the "
                                     "desired angles")
_GPC = frozenset({"adrc-gpc"})
READINGS = {r.name: r for r in (
    Reading("simulink", "noise as Simulink's band-limited white noise at its default sample time: a sample of "
                        "variance P / 0.1 held 0.1 s", {"conditions.noise.convention": "simulink",
                                                        "conditions.noise.sample_time": 0.1}, noisy_only=True),
    Reading("y-fed", "eq. (28) as printed: the GPC feeds back the measured y (both loops)",
            {"control.position.gpc.feedback": "measurement", "control.attitude.gpc.feedback": "measurement"},
            _GPC, noisy_only=True),
    Reading("pz40", "the position PID with P_z = 40 (a zero dropped from the printed 4)", {"readings.pid": "pz40"},
            frozenset({"pid"})),
    Reading("measured-angles", "eq. (4) at the measured roll and pitch", {"readings.angles": "measured"}),
    Reading("measured-angles-bounded", "eq. (4) at the measured roll and pitch, cos phi cos theta >= cos 60 deg",
            {"readings.angles": "measured-bounded"}),
    Reading("euler-eso", "forward-Euler ESOs (both loops)", {"control.position.eso.discretization": "euler",
                                                            "control.attitude.eso.discretization": "euler"},
            frozenset({"adrc", "adrc-gpc"})),
)}


def reading_named(name: str) -> Reading:
    """A reading of :data:`READINGS` by name, or ``a+b+...`` combining several."""
    parts = name.split("+")
    for n in parts:
        if n not in READINGS:
            raise ValueError(f"unknown reading {n!r}; allowed: {', '.join(READINGS)} (a+b combines)")
    out = READINGS[parts[0]]
    for n in parts[1:]:
        out = out + READINGS[n]
    return out


def with_reading(data: Mapping[str, Any], reading: Reading) -> dict:
    """An experiment mapping with the reading's keys set (a new mapping; ``data`` is left as it is)."""
    out = copy.deepcopy(dict(data))
    for path, value in reading.keys.items():
        node = out
        *parents, last = path.split(".")
        for k in parents:
            if not isinstance(node.get(k), dict):
                node[k] = {}
            node = node[k]
        node[last] = value
    return out


def load_configs(tables=(2, 3, 4), experiments=(), params: Overrides | None = None,
                 seed: int | None = None, reading: Reading = DEFAULT_READING) -> list[Experiment]:
    """Validated experiments: the shipped ones behind ``tables``, or the given files; ``params`` (a partial
    controller parameter file) applied over each experiment's own parameters; ``reading``'s keys over each."""
    names = list(experiments) or [EXPERIMENT_OF_TABLE[t] for t in tables]
    paths = [experiment_path(n) for n in names]
    exps = [experiment_from_mapping(with_reading(load_mapping(p), reading), str(p), params) for p in paths]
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
                     tick=None, only=None) -> dict:
    """Fly every configuration with each of its controllers over its seeds (:func:`seed_list`); return the
    JSON-shaped result.  ``wire``: fly as a lockstep launch (:class:`sim_bridge.experiment.Wire`).
    ``progress(text)`` gets a line per experiment, ``tick(done, total)`` a call per run.  ``only(exp, kind)``:
    fly only the controllers it accepts (the others have no cell).

    A configuration's ``paper_table`` selects the paper column; without one the key is its name.
    """
    t0 = time.perf_counter()
    plan = [(exp, seed_list(exp, seeds), [k for k in exp.spec.controllers if only is None or only(exp, k)])
            for exp in cfgs]
    tasks = [(exp, kind, s, wire, run_dir is not None and i == 0)
             for exp, ss, kinds in plan for kind in kinds for i, s in enumerate(ss)]
    results = iter(_fly_all(tasks, jobs, tick))
    out = {"tables": {}, "experiments": {},
           "wire": None if wire is None else {"hover": wire.hover, "thrust_range": list(wire.thrust_range)}}
    for exp, ss, kinds in plan:
        cfg = exp.spec
        table = cfg.paper_table
        key = str(table) if table is not None else cfg.name
        runs, cells = [], {}
        for kind in kinds:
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
            progress(f"{key} ({cfg.name}): {', '.join(LABELS[k] for k in kinds)}, {what}")
        if run_dir is not None and plots and runs:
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


def reading_tables(default_tables: dict, reading: Reading, cfgs: list[Experiment], **fly) -> dict:
    """The tables under ``reading`` (``cfgs``: the experiments with its keys): its cells flown where it can change
    them (:meth:`Reading.changes`), the default's elsewhere.  ``fly``: :func:`reproduce_tables`'s keywords."""
    got = reproduce_tables(cfgs, only=reading.changes, **fly)["tables"]
    return {t: {c: got.get(t, {}).get(c, cell) for c, cell in cells.items()} for t, cells in default_tables.items()}


DIVERGED_RATIO = 100.0   # a cell's mean this many times the paper's: the run left the envelope (counted diverged)


def _diverged(cell: dict) -> bool:
    """A cell with a diverged run, or a mean :data:`DIVERGED_RATIO` times the paper's (the runner stops a run only
    at |z| > 1e6 m, so x and y can run off while z stays)."""
    return cell["diverged"] > 0 or cell["ours"] > DIVERGED_RATIO * cell["paper"]


def fit_error(tables: dict) -> dict:
    """How near the paper a set of tables is: the mean |relative error| of the cells' means over the cells with a
    paper figure that did not diverge (:func:`_diverged`), their number and the number of diverged cells."""
    cells = [cell for t in tables.values() for c in t.values() for cell in c.values() if math.isfinite(cell["paper"])]
    errs = [abs(cell["rel_error"]) for cell in cells if not _diverged(cell)]
    return {"mean_abs_rel_error": math.fsum(errs) / len(errs) if errs else math.nan,
            "cells": len(cells), "diverged": len(cells) - len(errs)}


def _fit_text(fit: dict) -> str:
    text = f"{100 * fit['mean_abs_rel_error']:.1f}%"
    return text + (f" ({fit['diverged']} diverged)" if fit["diverged"] else "")


def _short_cell(cell: dict) -> str:
    if _diverged(cell):
        return "diverged" if cell["diverged"] else f"diverged ({cell['ours']:.1e})"
    err = cell["rel_error"]
    return f"{cell['ours']:.4f} {100 * err:+.1f}%" if math.isfinite(err) else f"{cell['ours']:.4f}"


def format_readings(default_tables: dict, readings: Mapping[str, dict]) -> str:
    """Each reading's cells beside the default's (mean over the seeds, error against the paper), table by table,
    and each one's :func:`fit_error` over all the tables."""
    cols = {"default": default_tables, **readings}
    width = max(16, *(len(n) for n in cols))
    lines = []
    for t, cells in default_tables.items():
        lines.append(f"{'Table ' + t if t.isdigit() else t} (IAE)".ljust(16) + f"| {'paper':>7s} "
                     + "".join(f"| {n:<{width}s} " for n in cols))
        lines.append("-" * len(lines[-1]))
        for c in cells:
            for a in AXES:
                paper = cells[c][a]["paper"]
                lines.append(f"{c:>9s} {a:>5s} | {_num(paper)} "
                             + "".join(f"| {_short_cell(tabs[t][c][a]):<{width}s} " for tabs in cols.values()))
        lines.append("")
    lines.append("mean |err| over the cells: " + ", ".join(f"{n} {_fit_text(fit_error(tabs))}"
                                                         for n, tabs in cols.items()))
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
    names = list(READINGS) if args.readings else list(dict.fromkeys(args.reading or ()))
    try:
        chosen = [reading_named(n) for n in names]
    except ValueError as exc:
        raise UsageError(f"--reading: {exc}") from None
    cfgs = load_configs(tables, args.experiment or (), params, args.seed)  # all input checked before any write
    readings = [(r, load_configs(tables, args.experiment or (), params, args.seed, r)) for r in chosen]
    wire = paper_wire() if args.wire else None
    run_dir = make_run_dir(args.out, "reproduce")

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    tick = _terminal_tick(sys.stderr) if sys.stderr.isatty() else None
    fly = dict(progress=progress, seeds=seeds, wire=wire, jobs=args.jobs or default_jobs(), tick=tick)
    result = reproduce_tables(cfgs, run_dir, plots=not args.no_plots, **fly)
    if readings:
        result["readings"] = {}
        for r, rcfgs in readings:
            progress(f"reading {r.name}: {r.what}")
            tabs = reading_tables(result["tables"], r, rcfgs, **fly)
            result["readings"][r.name] = {"what": r.what, "keys": dict(r.keys), "tables": tabs,
                                          "fit": fit_error(tabs)}
        result["fit"] = fit_error(result["tables"])
    result["run_dir"] = str(run_dir)
    write_json(run_dir / "results.json", result)
    if args.json:
        print(dumps(result))
    elif readings:
        print(format_readings(result["tables"], {n: v["tables"] for n, v in result["readings"].items()}))
        print(f"\nmean over the seeds; err = (mean - paper) / paper; a reading's cells it cannot change are the "
              f"default's.  Run folder: {run_dir}")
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


# The README's "Where we differ from the paper": its figures, regenerated by differences_markdown().
README_SEEDS = 4           # seeds per noisy cell there (a fast test regenerates it); --readings flies 20
DIFFER_START, DIFFER_END = "<!-- differ:start -->", "<!-- differ:end -->"
README_READINGS = ("simulink", "y-fed", "simulink+y-fed", "pz40", "simulink+pz40", "simulink+y-fed+pz40",
                   "measured-angles", "measured-angles-bounded", "euler-eso")


def _iae(tables: dict, table: int, ctrl: str, axes=AXES) -> str:
    """The cells' means of one controller in one table, as ``a / b / c``."""
    cells = tables[str(table)][ctrl]
    return " / ".join("diverged" if _diverged(cells[a]) else f"{cells[a]['ours']:.4f}" for a in axes)


def _paper(table: int, ctrl: str, axes=AXES) -> str:
    return " / ".join(f"{PAPER_IAE[table][ctrl][a]:.4f}" for a in axes)


def _fit_row(name: str, what: str, tables: dict) -> str:
    per = [_fit_text(fit_error({t: tables[t]})) for t in ("2", "3", "4")]
    return f"| `{name}` | {what} | " + " | ".join(per) + f" | {_fit_text(fit_error(tables))} |"


def _setpoint_traits(reading: Reading) -> dict:
    """What the Table 2 runs show beside their IAE: the PID's z overshoot below the set-point, the ADRC-GPC's
    largest tilt in its first 30 ms, and its largest |U1| and last time flown (a divergence ends the run)."""
    exp = load_configs((2,), reading=reading)[0]
    pid, gpc = run_experiment(exp, "pid"), run_experiment(exp, "adrc-gpc")
    early = gpc.t < 0.03 + 1e-9
    return {"overshoot": max(0.0, -float(pid.state[:, 2].min())),
            "tilt": float(abs(gpc.state[early, 3:5]).max()),
            "u1": float(abs(gpc.command[:, 0]).max()), "t_end": float(gpc.t[-1])}


def differences_markdown(seeds: int = README_SEEDS, jobs: int | None = None) -> str:
    """The README's "Where we differ from the paper" between :data:`DIFFER_START` and :data:`DIFFER_END`: each
    difference, its cause and our figures under the default and under the readings (:data:`README_READINGS`),
    means over ``seeds`` seeds of each noisy experiment."""
    fly = dict(seeds=seeds, jobs=jobs or default_jobs())
    default = reproduce_tables(load_configs(), **fly)["tables"]
    reads = {n: reading_tables(default, reading_named(n), load_configs(reading=reading_named(n)), **fly)
             for n in README_READINGS}
    printed, pz40 = _setpoint_traits(DEFAULT_READING), _setpoint_traits(READINGS["pz40"])
    measured = _setpoint_traits(READINGS["measured-angles"])
    fits = {n: fit_error(t) for n, t in {"default": default, **reads}.items()}
    best = min((n for n in fits if fits[n]["diverged"] == 0), key=lambda n: fits[n]["mean_abs_rel_error"])
    xyz = ("x", "y", "z")
    d, r = default, reads
    rows = [_fit_row("default", DEFAULT_READING.what, default)]
    rows += [_fit_row(n, reading_named(n).what if "+" not in n else "together", reads[n]) for n in README_READINGS]
    return "\n".join([
        DIFFER_START,
        f"Generated by `sim_bridge.reproduce.differences_markdown()` and checked by "
        f"`tests/test_readme_differences.py`: means over seeds 1-{seeds} of each noisy experiment ({seeds} to keep "
        f"the check fast, so the heavy-tailed cells, PID z and the circle's ADRC-GPC, move with another draw; "
        f"`adrc-sitl reproduce --readings` flies 20). Each reading is flown with `adrc-sitl reproduce --reading "
        f"NAME` (`a+b` combines) and printed beside the default cell by cell. Fit: the mean |relative error| "
        f"against the paper over the cells of Tables 2-4 (a cell {DIVERGED_RATIO:.0f} times the paper's or with a "
        f"diverged run is counted as diverged, outside the mean).",
        "",
        f"| reading | what | Table 2 | Table 3 | Table 4 | all {fits['default']['cells']} cells |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"- **Measurement noise (`conditions.noise.convention`).** Section V-B gives noise *powers* P, the "
        f"parameter of Simulink's band-limited white noise block; the block draws a sample of variance P / Ts "
        f"every Ts and holds it, Ts 0.1 s by default. We draw one of variance P / 0.005 every period "
        f"(`per-period`, default). With `simulink` (Ts 0.1 s) Table 3 ADRC-GPC x / y / z / psi is "
        f"{_iae(r['simulink'], 3, 'ADRC-GPC')} with the GPC on z1 and {_iae(r['simulink+y-fed'], 3, 'ADRC-GPC')} "
        f"with eq. (28) as printed (`simulink+y-fed`), against the paper's {_paper(3, 'ADRC-GPC')} (default "
        f"{_iae(d, 3, 'ADRC-GPC')}): under that noise feeding z1 or y no longer matters, and the psi cell comes "
        f"near the paper's. The circle moves the other way: Table 4 ADRC-GPC x / y / z "
        f"{_iae(r['simulink'], 4, 'ADRC-GPC', xyz)} (paper {_paper(4, 'ADRC-GPC', xyz)}, default "
        f"{_iae(d, 4, 'ADRC-GPC', xyz)}).",
        f"- **The GPC feeds back the ESO estimate z1 (`gpc.feedback`).** Eq. (28) writes y(k); the paper's noise "
        f"analysis (Fig. 4, eq. (35)) lets noise reach the loop only through the ESO, which holds when the GPC acts "
        f"on z1. Noise-free both give the same response. With our per-period noise the measured y passes the "
        f"high-frequency gain of the GPC law (about 4850 in the position loop, 1e5 in the attitude loop): `y-fed` "
        f"(both loops) gives Table 3 ADRC-GPC {_iae(r['y-fed'], 3, 'ADRC-GPC')}.",
        f"- **PID: the printed P_z = 4, or 40 (`readings.pid: pz40`).** A PD-dominated loop on a double integrator "
        f"without overshoot has IAE about kd/kp: 4/6 = 0.667 for x and y and 4/4 = 1.0 for z, so the paper's z "
        f"of 0.390 \"with a large overshoot\" needs a larger P_z than printed. With P_z = 40 Table 2 PID x / y / z is "
        f"{_iae(r['pz40'], 2, 'PID', xyz)} against the paper's {_paper(2, 'PID', xyz)} (printed gains "
        f"{_iae(d, 2, 'PID', xyz)}): z overshoots the set-point by {pz40['overshoot']:.3f} m "
        f"(printed: {printed['overshoot']:.3f} m) and x and y differ as the paper's do. Table 3 PID z becomes "
        f"{_iae(r['pz40'], 3, 'PID', 'z')} (paper {_paper(3, 'PID', 'z')}). The PID psi cells stay off "
        f"({_iae(d, 2, 'PID', ['psi'])} against {_paper(2, 'PID', ['psi'])}): the paper's is below kd/kp = 0.133 "
        f"of the printed attitude gains.",
        f"- **Eq. (4) at the desired angles (`readings.angles`).** The paper does not say which roll and pitch "
        f"U1 = U_z / (cos phi cos theta) is evaluated at; we use the desired ones eq. (5)-(6) just gave. On the "
        f"unit steps the GPC's first move asks reverse thrust (U_z < 0) at about 1 rad of roll and pitch, and the "
        f"fast attitude loop swings the vehicle to {printed['tilt']:.2f} rad in the first 30 ms, past pi/2. The "
        f"desired angles are arctangents inside (-pi/2, pi/2), so the printed form never meets the singularity; "
        f"the measured ones cross it: cos phi cos theta passes zero, U1 grows without bound and changes sign, the "
        f"horizontal thrust points the wrong way, the laws ask for more, eq. (5)-(6) saturate at +-pi/2 and hold "
        f"the vehicle there (`measured-angles`: Table 2 ADRC-GPC |U1| reaches {measured['u1']:.1e} m/s^2 and the "
        f"run ends at t = {measured['t_end']:.2f} s; Table 3 ADRC also runs off). It is not an algebraic loop (the "
        f"attitude is measured before the inversion). Flooring cos phi cos theta at cos 60 deg "
        f"(`measured-angles-bounded`) removes it: Table 2 ADRC-GPC {_iae(r['measured-angles-bounded'], 2, 'ADRC-GPC')}"
        f" (default {_iae(d, 2, 'ADRC-GPC')}).",
        f"- **ADRC psi** (Table 2: {_iae(d, 2, 'ADRC', ['psi'])} against {_paper(2, 'ADRC', ['psi'])}) is the ideal "
        f"2/omega_c = 2/80 of an ADRC loop whose observer does not lag; forward-Euler ESOs (`euler-eso`) give "
        f"{_iae(r['euler-eso'], 2, 'ADRC', ['psi'])}, so the paper's observer likely lagged more than the ZOH "
        f"current form, but with them the ADRC-GPC loops diverge.",
        f"- **Circle psi (Table 4)**: ours is the disturbance experiment's (ADRC-GPC {_iae(d, 4, 'ADRC-GPC', ['psi'])}"
        f", paper {_paper(4, 'ADRC-GPC', ['psi'])}). With J_x = J_y (Table 1) nothing in eq. (1) couples the "
        f"circle into yaw; the paper's five-fold rise points to a coupling or yaw reference its text does not give. "
        f"No reading here changes it.",
        f"- **Circle x, y** depend on the speed and run length, which the paper does not give; we chose x = cos t, "
        f"y = sin t over 10 s before comparing. The ADRC column is then near its analytic value (a (s + 2.8)^-2 "
        f"loop lags a 1 rad/s circle by 0.64 m): {_iae(d, 4, 'ADRC', xyz)} against {_paper(4, 'ADRC', xyz)}.",
        f"- **Best fit.** By the mean |relative error| over the {fits['default']['cells']} cells, `{best}` "
        f"fits the paper best "
        f"({_fit_text(fits[best])} against the default's {_fit_text(fits['default'])}). The shipped default stays "
        f"as it is (per-period noise, the GPC on z1, the printed gains, eq. (4) at the desired angles) so that our "
        f"published figures, their regression pins and the batch simulator keep reproducing it; the readings are "
        f"options beside it (`conditions.noise.convention` and `sample_time`, `control.*.gpc.feedback`, "
        f"`readings.pid`, `readings.angles` in an experiment file).",
        DIFFER_END,
    ])


def readme_differences(text: str) -> str:
    """The generated block of a README's text, markers included (empty without them)."""
    i, j = text.find(DIFFER_START), text.find(DIFFER_END)
    return text[i:j + len(DIFFER_END)] if 0 <= i < j else ""
