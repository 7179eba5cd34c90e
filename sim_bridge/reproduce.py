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
"diverged": runs, "median", "min", "max"}`` (under some readings the spread is
heavy-tailed: a seed that tilts the vehicle near pi/2 makes eq. (4) ask for a huge U1);
``in_2sd`` and ``sd`` are null for one run of a noisy experiment.  ``experiments.<n>`` names the experiment and its ``seeds``.

Readings (``--reading NAME``, repeatable; ``--readings``: those of
:data:`READINGS` that are not the default's) fly the experiments again under a
reading of what the paper prints ambiguously and print each beside the
default, cell by cell, with the mean |relative error| over the cells
(:func:`fit_error`).  A reading is a set of keys over the experiment file
(:class:`Reading`); ``a+b`` combines two.
Each question the paper leaves open has its readings (:data:`DIMENSIONS`:
the noise of Section V-B, the output eq. (28) feeds back, the position PID's
P_z, the discrete form of the ESO of eq. (9), the angles of eq. (4)), the
default's first: the experiment files fly the combination that fits Tables
2-4 best.  ``--combinations`` flies every combination (:func:`combinations`,
:func:`combination_tables`) and ranks them by that fit.
:func:`differences_markdown` gives the README's "Where we differ from the
paper" from these runs.
"""
from __future__ import annotations

import argparse
import itertools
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
from sim_bridge.config import merge
from sim_bridge.experiment import Experiment, Wire, experiment_from_mapping, paper_wire, run_experiment
from sim_bridge.paper import EXPERIMENT_OF_TABLE, PAPER_IAE

__all__ = ["add_arguments", "run", "load_configs", "reproduce_tables", "format_table", "DEFAULT_SEEDS",
           "is_noisy", "seed_list", "cell_stats", "default_jobs", "Reading", "READINGS", "DIMENSIONS", "reading_named",
           "combinations", "combination_tables", "format_combinations",
           "with_reading", "fit_error", "format_readings", "differences_markdown",
           "README_SEEDS", "DIFFER_START", "DIFFER_END", "readme_differences", "reading_tables", "PREVIOUS_DEFAULT"]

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
    p.add_argument("--readings", action="store_true",
                   help="beside the default, fly every named reading other than the default's")
    p.add_argument("--combinations", action="store_true",
                   help="fly every combination of the readings (one per question the paper leaves open: noise, the "
                        "GPC's feedback, the position PID, the ESO form, eq. (4)'s angles) and rank them by their "
                        "fit to the paper")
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


DEFAULT_READING = Reading("default", "what we fly: Simulink's held noise, the GPC on y, P_z = 40, forward-Euler "
                                     "ESOs, eq. (4) at the desired angles")
_GPC, _ESO, _PID = frozenset({"adrc-gpc"}), frozenset({"adrc", "adrc-gpc"}), frozenset({"pid"})
READINGS = {r.name: r for r in (
    Reading("simulink", "noise as Simulink's band-limited white noise at its default sample time: a sample of "
                        "variance P / 0.1 held 0.1 s", {"conditions.noise.convention": "simulink",
                                                        "conditions.noise.sample_time": 0.1}, noisy_only=True),
    Reading("per-period", "noise drawn every control period: a sample of variance P / 0.005 each 5 ms",
            {"conditions.noise.convention": "per-period", "conditions.noise.sample_time": 0.005}, noisy_only=True),
    Reading("y-fed", "eq. (28) as printed: the GPC feeds back the measured y (both loops)",
            {"readings.feedback": "measurement"}, _GPC),
    Reading("z1-fed", "the GPC feeds back the ESO estimate z1 (both loops)", {"readings.feedback": "estimate"},
            _GPC),
    Reading("pz40", "the position PID with P_z = 40 (a zero dropped from the printed 4)", {"readings.pid": "pz40"},
            _PID),
    Reading("printed", "the position PID as printed (P_z = 4)", {"readings.pid": "printed"}, _PID),
    Reading("euler-eso", "forward-Euler ESOs (both loops)", {"readings.eso": "euler"}, _ESO),
    Reading("zoh-eso", "ZOH current ESOs (both loops)", {"readings.eso": "zoh-current"}, _ESO),
    Reading("desired-angles", "eq. (4) at the desired roll and pitch of eq. (5)-(6)", {"readings.angles": "desired"}),
    Reading("measured-angles", "eq. (4) at the measured roll and pitch", {"readings.angles": "measured"}),
    Reading("measured-angles-bounded", "eq. (4) at the measured roll and pitch, cos phi cos theta >= cos 60 deg",
            {"readings.angles": "measured-bounded"}),
)}
# What the paper leaves open, one dimension each (noise, the GPC's feedback, the position PID, the ESO form, the
# angles of eq. (4)): the readings of each, the default's first.  A combination takes one of each.
DIMENSIONS = (("simulink", "per-period"), ("y-fed", "z1-fed"), ("pz40", "printed"), ("euler-eso", "zoh-eso"),
              ("desired-angles", "measured-angles", "measured-angles-bounded"))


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


def combinations() -> dict[str, tuple[str, ...]]:
    """Every combination of one reading per dimension of :data:`DIMENSIONS`: its readings, by its name (the
    readings that are not the default's, joined by ``+``; ``default`` when none)."""
    out = {}
    for parts in itertools.product(*DIMENSIONS):
        name = "+".join(p for p, dim in zip(parts, DIMENSIONS) if p != dim[0]) or DEFAULT_READING.name
        out[name] = parts
    return out


def with_reading(data: Mapping[str, Any], reading: Reading) -> dict:
    """An experiment mapping with the reading's keys merged over it (a new mapping; ``data`` is left as it is)."""
    over: dict = {}
    for path, value in reading.keys.items():
        *parents, last = path.split(".")
        node = over
        for k in parents:
            node = node.setdefault(k, {})
        node[last] = value
    return merge(data, over)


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
    return exp.conditions.noise.enabled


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


def combination_tables(tables=(2, 3, 4), seeds: int | None = None, jobs: int = 1, tick=None,
                       seed: int | None = None) -> dict[str, dict]:
    """The tables of every combination of readings (:func:`combinations`), by its name, each run flown once: a
    law's cells depend only on the readings that can change its runs (:meth:`Reading.changes`), so every
    combination that agrees on those shares them.  ``seeds``, ``jobs``, ``tick``: :func:`reproduce_tables`'s;
    ``seed``: the first seed (default: each experiment's)."""
    base = {t: load_configs((t,), seed=seed)[0] for t in tables}
    plan = {name: [(t, kind, tuple(r for r in parts if READINGS[r].changes(exp, kind)))
                   for t, exp in base.items() for kind in exp.spec.controllers]
            for name, parts in combinations().items()}
    groups = {}
    for keys in plan.values():
        for key in keys:
            if key not in groups:
                t, _, parts = key
                reading = reading_named("+".join(parts)) if parts else DEFAULT_READING
                groups[key] = load_configs((t,), seed=seed, reading=reading)[0]
    seeds_of = {key: seed_list(exp, seeds) for key, exp in groups.items()}
    results = iter(_fly_all([(exp, key[1], s, None, False) for key, exp in groups.items() for s in seeds_of[key]],
                            jobs, tick))
    cells = {}
    for key, exp in groups.items():
        got = [next(results) for _ in seeds_of[key]]
        paper = PAPER_IAE.get(key[0], {}).get(LABELS[key[1]], {})
        cells[key] = {a: cell_stats([g[a] for g in got], paper.get(a, math.nan), is_noisy(exp)) for a in AXES}
    return {name: {str(t): {LABELS[kind]: cells[(t, kind, parts)] for t2, kind, parts in keys if t2 == t}
                   for t in base} for name, keys in plan.items()}


def format_combinations(tables: Mapping[str, dict]) -> str:
    """The combinations ranked by :func:`fit_error` (the diverged ones last), with the fit of each table."""
    fits = {n: fit_error(t) for n, t in tables.items()}
    order = sorted(fits, key=lambda n: (fits[n]["diverged"] > 0, fits[n]["mean_abs_rel_error"]))
    width = max(len(n) for n in fits)
    head = f"{'':>4s} {'combination':<{width}s} | " + " | ".join(f"{'Table ' + t:>17s}" for t in next(iter(
        tables.values()))) + f" | {'all':>17s}"
    lines = [head, "-" * len(head)]
    for i, n in enumerate(order, 1):
        per = [_fit_text(fit_error({t: c})) for t, c in tables[n].items()]
        lines.append(f"{i:>4d} {n:<{width}s} | " + " | ".join(f"{x:>17s}" for x in per)
                     + f" | {_fit_text(fits[n]):>17s}")
    return "\n".join(lines)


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
    defaults = {dim[0] for dim in DIMENSIONS}      # what the experiment files fly already
    names = ([n for n in READINGS if n not in defaults] if args.readings
             else list(dict.fromkeys(args.reading or ())))
    try:
        chosen = [reading_named(n) for n in names]
    except ValueError as exc:
        raise UsageError(f"--reading: {exc}") from None
    if args.combinations:
        given = [f for f, v in (("--experiment", args.experiment), ("--params", args.params), ("--wire", args.wire),
                                ("--reading", args.reading), ("--readings", args.readings)) if v]
        if given:
            raise UsageError(f"--combinations flies the shipped experiments in-process under every combination of "
                             f"the readings; not with {', '.join(given)}")
        return _run_combinations(args, tables, seeds)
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


def _run_combinations(args, tables, seeds) -> int:
    """``reproduce --combinations``: every combination's fit, ranked; ``results.json`` holds their tables."""
    run_dir = make_run_dir(args.out, "reproduce")
    tick = _terminal_tick(sys.stderr) if sys.stderr.isatty() else None
    got = combination_tables(tables, seeds, args.jobs or default_jobs(), tick, args.seed)
    parts = combinations()
    result = {"combinations": {n: {"readings": list(parts[n]), "fit": fit_error(t), "tables": t}
                               for n, t in got.items()}, "run_dir": str(run_dir)}
    write_json(run_dir / "results.json", result)
    if args.json:
        print(dumps(result))
    else:
        print(format_combinations(got))
        print(f"\nfit: mean |err| over the cells, err = (mean - paper) / paper (means over the seeds); a name lists "
              f"the readings other than the default's ({', '.join(d[0] for d in DIMENSIONS)}).  Run folder: "
              f"{run_dir}")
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
PREVIOUS_DEFAULT = "per-period+z1-fed+printed+zoh-eso"    # the readings flown by default before this fit
README_READINGS = ("per-period", "z1-fed", "printed", "zoh-eso", "measured-angles", "measured-angles-bounded",
                   "z1-fed+zoh-eso", "per-period+z1-fed+zoh-eso", PREVIOUS_DEFAULT)
_WHAT = {"z1-fed+zoh-eso": "together", "per-period+z1-fed+zoh-eso": "together",
         PREVIOUS_DEFAULT: "the previous default: noise per period, GPC on z1, the printed gains, ZOH ESOs"}


def _iae(tables: dict, table: int, ctrl: str, axes=AXES) -> str:
    """The cells' means of one controller in one table, as ``a / b / c``."""
    cells = tables[str(table)][ctrl]
    return " / ".join("diverged" if _diverged(cells[a]) else f"{cells[a]['ours']:.4f}" for a in axes)


def _spread(tables: dict, table: int, ctrl: str, axis: str) -> str:
    """One cell's spread over its seeds: ``median M, from A to B``."""
    c = tables[str(table)][ctrl][axis]
    return f"median {c['median']:.4f}, from {c['min']:.4f} to {c['max']:.4f}"


def _paper(table: int, ctrl: str, axes=AXES) -> str:
    return " / ".join(f"{PAPER_IAE[table][ctrl][a]:.4f}" for a in axes)


def _fit_row(name: str, what: str, tables: dict) -> str:
    per = [_fit_text(fit_error({t: tables[t]})) for t in ("2", "3", "4")]
    return f"| `{name}` | {what} | " + " | ".join(per) + f" | {_fit_text(fit_error(tables))} |"


def _diverged_laws(tables: dict) -> str:
    """The controllers with a diverged cell, table by table, as ``Table 3 ADRC-GPC, ...``."""
    return ", ".join(f"Table {t} {c}" for t, cells in tables.items() for c, axes in cells.items()
                     if any(_diverged(cell) for cell in axes.values()))


def _setpoint_traits(reading: Reading) -> dict:
    """What the Table 2 runs show beside their IAE: the PID's z overshoot below the set-point and the ADRC-GPC's
    largest tilt in its first 30 ms."""
    exp = load_configs((2,), reading=reading)[0]
    pid, gpc = run_experiment(exp, "pid"), run_experiment(exp, "adrc-gpc")
    early = gpc.t < 0.03 + 1e-9
    return {"overshoot": max(0.0, -float(pid.state[:, 2].min())), "tilt": float(abs(gpc.state[early, 3:5]).max())}


def _run_end(reading: Reading, table: int, kind: str) -> dict:
    """The largest |U1| of a run (the experiment's own seed) and the last time it flew (a divergence ends it)."""
    r = run_experiment(load_configs((table,), reading=reading)[0], kind)
    return {"u1": float(abs(r.command[:, 0]).max()), "t_end": float(r.t[-1])}


def differences_markdown(seeds: int = README_SEEDS, jobs: int | None = None) -> str:
    """The README's "Where we differ from the paper" between :data:`DIFFER_START` and :data:`DIFFER_END`: each
    difference, its cause and our figures under the default and under the other readings (the fit of every
    combination, :func:`combination_tables`; rows for :data:`README_READINGS`), means over ``seeds`` seeds of
    each noisy experiment."""
    every = combination_tables(seeds=seeds, jobs=jobs or default_jobs())
    fits = {n: fit_error(t) for n, t in every.items()}
    ranked = sorted((n for n in fits if fits[n]["diverged"] == 0), key=lambda n: fits[n]["mean_abs_rel_error"])
    best, d, r = ranked[0], every["default"], every
    default_traits, printed = _setpoint_traits(DEFAULT_READING), _setpoint_traits(READINGS["printed"])
    off = _run_end(READINGS["measured-angles"], 3, "adrc-gpc")
    cells = fits["default"]["cells"]
    xyz = ("x", "y", "z")
    rows = [_fit_row("default", DEFAULT_READING.what, d)]
    rows += [_fit_row(n, _WHAT.get(n) or reading_named(n).what, r[n]) for n in README_READINGS]
    verdict = "" if best == "default" else f", not the default ({_fit_text(fits['default'])})"
    chosen = ": that is why it is the default" if best == "default" else ""
    previous = " / ".join(_fit_text(fit_error({t: r[PREVIOUS_DEFAULT][t]})) for t in ("2", "3", "4"))
    past = "past" if default_traits["tilt"] > math.pi / 2 else "near"
    questions = ", ".join(" | ".join(f"`{n}`" for n in dim) for dim in DIMENSIONS)
    return "\n".join([
        DIFFER_START,
        f"Generated by `sim_bridge.reproduce.differences_markdown()` and checked by "
        f"`tests/test_readme_differences.py`: means over seeds 1-{seeds} of each noisy experiment ({seeds} to keep "
        f"the check fast, so a cell that is heavy-tailed under a reading, where a seed tilts the vehicle near pi/2, "
        f"moves with another draw; `adrc-sitl reproduce --readings` and `--combinations` fly 20). Each reading is flown with `adrc-sitl "
        f"reproduce --reading NAME` (`a+b` combines) and printed beside the default cell by cell; `--combinations` "
        f"flies every combination of one reading per question ({questions}; the default's first) and ranks them. "
        f"Fit: the mean |relative error| against the paper over the cells of Tables 2-4 (a cell "
        f"{DIVERGED_RATIO:.0f} times the paper's or with a diverged run is counted as diverged, outside the mean).",
        "",
        f"| reading | what | Table 2 | Table 3 | Table 4 | all {cells} cells |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"- **Best fit.** Of the {len(fits)} combinations `{best}` fits the paper best{verdict} "
        f"({_fit_text(fits[best])} over the {cells} cells){chosen}; next come `{ranked[1]}` "
        f"({_fit_text(fits[ranked[1]])}) and `{ranked[2]}` ({_fit_text(fits[ranked[2]])}), and the previous default "
        f"`{PREVIOUS_DEFAULT}` gives {_fit_text(fits[PREVIOUS_DEFAULT])} ({previous} in Tables 2 / 3 / 4). Each "
        f"reading is an "
        f"option of an experiment file (`conditions.noise.convention` and `sample_time`, `readings.feedback`, "
        f"`readings.pid`, `readings.eso`, `readings.angles`); `launch`, the companion, the vehicle and "
        f"`montecarlo` fly the same default and each reading.",
        f"- **Measurement noise (`conditions.noise.convention`).** Section V-B gives noise *powers* P, the "
        f"parameter of Simulink's band-limited white noise block; the block draws a sample of variance P / Ts "
        f"every Ts and holds it, Ts 0.1 s by default, and so do we (`simulink`). `per-period` draws one of "
        f"variance P / 0.005 every 5 ms period, 4.5 times the standard deviation and white up to 100 Hz: fed back "
        f"as eq. (28) prints, it passes the high-frequency gain of the GPC law (about 4850 in the position loop, "
        f"1e5 in the attitude loop), and Table 3 ADRC-GPC x / y / z / psi becomes "
        f"{_iae(r['per-period'], 3, 'ADRC-GPC')} against the paper's {_paper(3, 'ADRC-GPC')} (default "
        f"{_iae(d, 3, 'ADRC-GPC')}); the mean is heavy-tailed, a seed that tilts the vehicle near pi/2 carries it "
        f"(z over the {seeds} seeds: {_spread(r['per-period'], 3, 'ADRC-GPC', 'z')}). Under that noise the "
        f"GPC has to act on the ESO's z1 (`per-period+z1-fed+zoh-eso`: "
        f"{_iae(r['per-period+z1-fed+zoh-eso'], 3, 'ADRC-GPC')}), and the psi cell stays off.",
        f"- **The GPC feeds back y (`readings.feedback`).** Eq. (28) writes y(k); the paper's noise analysis (Fig. "
        f"4, eq. (35)) lets noise reach the loop only through the ESO, which holds when the GPC acts on z1 "
        f"(`z1-fed`). Under the held noise Table 3 is the same either way (ADRC-GPC with the ZOH ESOs: "
        f"{_iae(r['zoh-eso'], 3, 'ADRC-GPC')} fed y, {_iae(r['z1-fed+zoh-eso'], 3, 'ADRC-GPC')} fed z1), but in "
        f"the circle the estimate lags: Table 4 ADRC-GPC x / y / z {_iae(r['z1-fed+zoh-eso'], 4, 'ADRC-GPC', xyz)} "
        f"fed z1 against {_iae(r['zoh-eso'], 4, 'ADRC-GPC', xyz)} fed y (paper {_paper(4, 'ADRC-GPC', xyz)}). "
        f"With the forward-Euler ESOs the GPC fed z1 diverges (`z1-fed`: {_diverged_laws(r['z1-fed'])}).",
        f"- **PID: P_z = 40 (`readings.pid: pz40`), not the printed 4 (`printed`).** A PD-dominated loop on a "
        f"double integrator without overshoot has IAE about kd/kp: 4/6 = 0.667 for x and y and 4/4 = 1.0 for z, "
        f"so the paper's z of 0.390 \"with a large overshoot\" needs a larger P_z than printed. With P_z = 40 "
        f"Table 2 PID x / y / z is {_iae(d, 2, 'PID', xyz)} against the paper's {_paper(2, 'PID', xyz)} (printed "
        f"gains {_iae(r['printed'], 2, 'PID', xyz)}): z overshoots the set-point by {default_traits['overshoot']:.3f}"
        f" m (printed: {printed['overshoot']:.3f} m) and x and y differ as the paper's do. Table 3 PID z is "
        f"{_iae(d, 3, 'PID', 'z')} (paper {_paper(3, 'PID', 'z')}, printed {_iae(r['printed'], 3, 'PID', 'z')}). "
        f"The PID psi cells stay off ({_iae(d, 2, 'PID', ['psi'])} against {_paper(2, 'PID', ['psi'])}): the "
        f"paper's is below kd/kp = 0.133 of the printed attitude gains.",
        f"- **Forward-Euler ESOs (`readings.eso: euler`).** The paper gives the ESO of eq. (9) in continuous time. "
        f"With the ZOH current observer (`zoh-eso`) Table 2 ADRC psi is {_iae(r['zoh-eso'], 2, 'ADRC', ['psi'])}, "
        f"the ideal 2/omega_c = 2/80 of an ADRC loop whose observer does not lag, against the paper's "
        f"{_paper(2, 'ADRC', ['psi'])}; forward-Euler ESOs give {_iae(d, 2, 'ADRC', ['psi'])}, so the paper's "
        f"observer likely lagged as the Euler form does. The position cells pay a little for it (Table 2 ADRC x "
        f"{_iae(d, 2, 'ADRC', 'x')}, ZOH {_iae(r['zoh-eso'], 2, 'ADRC', 'x')}, paper {_paper(2, 'ADRC', 'x')}).",
        f"- **Eq. (4) at the desired angles (`readings.angles`).** The paper does not say which roll and pitch "
        f"U1 = U_z / (cos phi cos theta) is evaluated at; we use the desired ones eq. (5)-(6) just gave. On the "
        f"unit steps the GPC's first move asks reverse thrust (U_z < 0) at about 1 rad of roll and pitch, and the "
        f"fast attitude loop swings the vehicle to {default_traits['tilt']:.2f} rad in the first 30 ms, {past} pi/2. "
        f"The desired angles are arctangents inside (-pi/2, pi/2), so the printed form never meets the "
        f"singularity; the measured ones can cross it: cos phi cos theta passes zero, U1 grows without bound and "
        f"changes sign, the horizontal thrust points the wrong way, the laws ask for more, eq. (5)-(6) saturate at "
        f"+-pi/2 and hold the vehicle there (`measured-angles`: diverged in {_diverged_laws(r['measured-angles'])}; "
        f"at seed 1 |U1| reaches {off['u1']:.1e} m/s^2 and the run ends at t = {off['t_end']:.2f} s). It is not an "
        f"algebraic loop (the attitude is measured before the inversion). Flooring cos phi cos theta at cos 60 deg "
        f"(`measured-angles-bounded`) removes it: Table 3 ADRC-GPC {_iae(r['measured-angles-bounded'], 3, 'ADRC-GPC')}"
        f" (default {_iae(d, 3, 'ADRC-GPC')}).",
        f"- **Circle psi (Table 4)**: ours is the disturbance experiment's (ADRC-GPC {_iae(d, 4, 'ADRC-GPC', ['psi'])}"
        f", paper {_paper(4, 'ADRC-GPC', ['psi'])}). With J_x = J_y (Table 1) nothing in eq. (1) couples the "
        f"circle into yaw; the paper's five-fold rise points to a coupling or yaw reference its text does not give. "
        f"No reading here changes it.",
        f"- **Circle x, y** depend on the speed and run length, which the paper does not give; we chose x = cos t, "
        f"y = sin t over 10 s before comparing. The ADRC column is then near its analytic value (a (s + 2.8)^-2 "
        f"loop lags a 1 rad/s circle by 0.64 m): {_iae(d, 4, 'ADRC', xyz)} against {_paper(4, 'ADRC', xyz)}.",
        DIFFER_END,
    ])


def readme_differences(text: str) -> str:
    """The generated block of a README's text, markers included (empty without them)."""
    i, j = text.find(DIFFER_START), text.find(DIFFER_END)
    return text[i:j + len(DIFFER_END)] if 0 <= i < j else ""
