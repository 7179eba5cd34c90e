"""Reproduce Tables 2-4 of the paper in-process (set-point, disturbance rejection, circle).

Flies each experiment of ``companion/experiments/`` with PID, ADRC and
ADRC-GPC through :func:`sim_bridge.experiment.run_experiment`, prints our IAE
beside the paper's with the relative error of each cell, and writes a run
folder: one CSV per experiment and controller, PNG figures (analogues of
Fig. 13-19) and ``results.json`` (the same object ``--json`` prints).
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

from companion.config import load_overrides
from companion.control.params import ControllerParams
from companion.control.schema import Overrides
from companion.metrics import AXES, LABELS
from companion.runfolder import dumps, make_run_dir, write_csv, write_json
from sim_bridge.experiment import Experiment, load_experiment, run_experiment
from sim_bridge.paper import EXPERIMENT_OF_TABLE, PAPER_IAE

__all__ = ["add_arguments", "run", "load_configs", "reproduce_tables", "format_table"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--table", type=int, choices=(2, 3, 4), action="append",
                   help="reproduce only this table (repeatable; default: all three)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout instead of the tables")
    p.add_argument("--experiment", action="append", metavar="FILE.yaml",
                   help="fly this experiment file instead (repeatable); compared with the paper's table named by "
                        "its paper_table key")
    p.add_argument("--params", metavar="PARAMS.yaml", help="controller parameter file (e.g. from 'tune auto')")
    p.add_argument("--seed", type=int, help="override every experiment's seed")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folder (default: ./runs)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def _rel(ours: float, paper: float) -> float:
    return (ours - paper) / paper if paper and math.isfinite(paper) else math.nan


def load_configs(tables=(2, 3, 4), experiments=(), params: Overrides | None = None,
                 seed: int | None = None) -> list[Experiment]:
    """Validated experiments: the shipped ones behind ``tables``, or the given files; ``params`` (a partial
    controller parameter file) applied over each experiment's own parameters."""
    names = list(experiments) or [EXPERIMENT_OF_TABLE[t] for t in tables]
    exps = [load_experiment(n, params) for n in names]
    return [e.with_seed(seed) if seed is not None else e for e in exps]


def reproduce_tables(cfgs: list[Experiment], run_dir: pathlib.Path | None = None, plots: bool = True,
                     progress=None) -> dict:
    """Fly every configuration with each of its controllers; return the JSON-shaped result.

    A configuration's ``paper_table`` selects the paper column; without one the key is its name.
    """
    out = {"tables": {}, "experiments": {}}
    for exp in cfgs:
        cfg = exp.spec
        table = cfg.paper_table
        key = str(table) if table is not None else cfg.name
        runs = []
        cells = {}
        for kind in cfg.controllers:
            t0 = time.perf_counter()
            res = run_experiment(exp, kind)
            runs.append(res)
            if progress:
                progress(f"{key} ({cfg.name}): {LABELS[kind]:8s} done in {time.perf_counter() - t0:.2f} s")
            paper = PAPER_IAE.get(table, {}).get(LABELS[kind], {})
            cells[LABELS[kind]] = {a: {"ours": res.iae[a], "paper": paper.get(a, math.nan),
                                       "rel_error": _rel(res.iae[a], paper.get(a, math.nan))} for a in AXES}
            if run_dir is not None:
                names, data = res.columns()
                write_csv(run_dir / f"{cfg.name}_{kind}.csv", names, data)
        out["tables"][key] = cells
        out["experiments"][key] = {"name": cfg.name, "duration": cfg.duration, "seed": exp.conditions.seed,
                                   "description": cfg.description}
        if run_dir is not None and plots:
            from companion.plots import PlotsUnavailable
            try:
                plot_experiment(runs, run_dir, cfg.name)
            except PlotsUnavailable as exc:
                if progress:
                    progress(f"figures skipped: {exc}")
                plots = False
    return out


def format_table(table: str, cells: dict) -> str:
    ctrls = list(cells)
    head = f"{'Table ' + table if table.isdigit() else table} (IAE)".ljust(19) + "".join(f"| {c:^26s}" for c in ctrls)
    sub = " " * 19 + "".join(f"| {'ours':>8s} {'paper':>8s} {'err':>7s} " for _ in ctrls)
    lines = [head, sub, "-" * len(sub)]
    for a in AXES:
        row = f"{a:>19s}"
        for c in ctrls:
            cell = cells[c][a]
            err = cell["rel_error"]
            ours = f"{cell['ours']:8.4f}" if math.isfinite(cell["ours"]) else f"{'diverged':>8s}"
            errs = f"{100 * err:+6.1f}%" if math.isfinite(err) else "    n/a"
            paper = f"{cell['paper']:8.4f}" if math.isfinite(cell["paper"]) else f"{'-':>8s}"
            row += f"| {ours} {paper} {errs} "
        lines.append(row)
    return "\n".join(lines)


def run(args) -> int:
    params = load_overrides(ControllerParams, args.params) if args.params else None
    tables = tuple(dict.fromkeys(args.table)) if args.table else (2, 3, 4)
    if args.seed is not None and args.seed < 0:
        from companion.cli import UsageError
        raise UsageError(f"--seed: value {args.seed} out of range; allowed >= 0")
    cfgs = load_configs(tables, args.experiment or (), params, args.seed)  # all input checked before any write
    run_dir = make_run_dir(args.out, "reproduce")

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    result = reproduce_tables(cfgs, run_dir, plots=not args.no_plots, progress=progress)
    result["run_dir"] = str(run_dir)
    write_json(run_dir / "results.json", result)
    if args.json:
        print(dumps(result))
    else:
        for t, cells in result["tables"].items():
            print(format_table(t, cells))
            print()
        print(f"err = (ours - paper) / paper.  Run folder: {run_dir}")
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
