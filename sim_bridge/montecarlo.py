"""Monte Carlo robustness over drawn vehicles, flown as one batch (embedded) or on a Dask cluster.

``adrc-sitl montecarlo [--experiment NAME|FILE] [--controller adrc-gpc|adrc|pid|all] [--profile paper|realistic]
[--vehicles N] [--spread 0.2] [--tau-spread S] [--seed S] [--workers K | --scheduler tcp://HOST:PORT] [--json] [--out DIR]``

Each vehicle perturbs the true m, kf, J_x, J_y, J_z of Table 1, each uniform within +-``spread``
(relative), drawn for all vehicles from one generator seeded ``S``
(:func:`sim_bridge.robustness.perturbations`, Section V-B's perturbation replaced by the draw), and
measures with its own noise, seeded ``[S, i]`` for vehicle i.  Every controller flies the same
vehicles.  The experiment is a :class:`sim_bridge.batch.Case` (``paper``: the experiment as
``run_experiment`` flies it; ``realistic``: its segment of the realistic mission, with the airframe's
limits); each run is judged by :func:`sim_bridge.batch.verdict` (*stable*: no divergence, no period
ended on the ground, within ``bound`` of the reference over the final ``window`` s; *settled*: within
``tolerance`` there).

Where it runs: in this process by default (the batch of :func:`sim_bridge.batch.fly_batch`, in chunks
of ``--chunk`` vehicles); ``--workers K`` starts a local Dask cluster of K processes; ``--scheduler
ADDRESS`` sends the chunks to a running Dask scheduler (the workers need this package installed).
Chunks are slices of the same draws and seeds, so every backend and chunk size gives the same
results.

``--json`` prints one object with these keys (stable names):

* ``experiment``, ``profile``, ``vehicles``, ``spread``, ``tau_spread`` (the rotors' time constants, a rotor
  airframe's missions; 0 otherwise), ``seed``, ``duration`` (s), ``periods``;
* ``criteria``: ``window`` (s), ``bound``, ``tolerance`` (m for x, y, z; rad for psi);
* ``perturbed``: the relative parameters drawn (``m``, ``kf``, ``Jx``, ``Jy``, ``Jz``, and ``motor_tau`` with
  ``--tau-spread``);
* ``controllers``: per law (``adrc-gpc``, ``adrc``, ``pid``): ``stable``, ``settled`` (fractions),
  ``settled_axis`` (per axis, the fraction stable and within ``tolerance`` on that axis),
  ``stable_count``, ``settled_count``, ``diverged_count``, ``ground_count``; ``iae``: per axis (``x``,
  ``y``, ``z``, ``psi``) ``p50``, ``p95``, ``max`` over the stable vehicles (eq. (49), m s or rad s;
  null when none is stable); ``worst``: the worst draws (unstable first, then by the sum of the four
  IAE), each ``draw``, ``stable``, ``settled``, ``diverged``, ``on_ground``, ``m``, ``kf``, ``Jx``, ``Jy``,
  ``Jz`` and ``iae`` (per axis, null when diverged);
* ``run``: ``backend`` (``embedded``, ``local-cluster`` or ``scheduler``), ``workers`` (null embedded),
  ``chunk``, and ``timing``: per law ``wall_s`` and ``vehicle_steps_per_s`` (one vehicle-step = one
  control period of one vehicle); ``run`` is the only key that depends on where and how fast it ran.

``--out DIR`` writes a run folder ``DIR/<UTC time>-montecarlo-<experiment>-<profile>`` at once (built
under a temporary name, then renamed): ``summary.json`` (the object above), ``draws.csv`` (one row
per vehicle and law: draw, law, m, kf, Jx, Jy, Jz, stable, settled, diverged, on_ground, periods,
iae_x, iae_y, iae_z, iae_psi) and ``iae_histogram.png`` (IAE per axis over the stable vehicles, the
laws overlaid; needs the ``plot`` extra).
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import pathlib
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from companion.control.params import CONTROLLER_KINDS
from companion.metrics import AXES, LABELS
from sim_bridge.batch import BatchResult, Case, Criteria, case_for, fly_batch, perturbation_array
from sim_bridge.batch.case import MODELS
from sim_bridge.config import PROFILES
from sim_bridge.robustness import PERTURBED, fly_mission_draws, mission_plan, perturbations

__all__ = ["add_arguments", "run", "draw_vehicles", "draw_motor_tau", "noise_seeds", "fly_chunk", "simulate", "summarize",
           "format_table", "WORST"]

WORST = 5
CHUNK = 2000      # vehicles per batch by default: past a few thousand the arrays outgrow the caches


def add_arguments(p) -> None:
    p.add_argument("--experiment", default=None, metavar="NAME|FILE",
                   help="shipped experiment (setpoint, disturbance, circle) or an experiment file (default setpoint)")
    p.add_argument("--controller", default="all", choices=(*CONTROLLER_KINDS, "all"),
                   help="the law in both loops, or all three side by side (default all)")
    p.add_argument("--mission", default=None, metavar="NAME|FILE",
                   help="fly this mission once per vehicle, in process, as launch flies it (instead of an experiment "
                        "in the batch simulator)")
    p.add_argument("--model", default=None, choices=MODELS,
                   help="the batch's link between the loops: wire (default; what launch flies: float32 ODOMETRY and "
                        "set-points, the thrust range of MPC_THR_HOVER, the mission's max_error) or paper (the paper "
                        "runner's loops in one process)")
    p.add_argument("--profile", default=None, choices=PROFILES,
                   help="vehicle profile (default paper; with --mission, the mission's)")
    p.add_argument("--vehicles", type=int, default=1000, metavar="N", help="vehicles drawn (default 1000)")
    p.add_argument("--spread", type=float, default=0.2, help="relative range of m, kf, J: +-spread (default 0.2)")
    p.add_argument("--tau-spread", type=float, default=0.0, metavar="S",
                   help="with --mission on a rotor airframe (profile x500): the rotors' time constants drawn too, "
                        "+-S relative (default 0)")
    p.add_argument("--seed", type=int, default=2026, help="seed of the draws and of the noise (default 2026)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds flown (default: the experiment's)")
    p.add_argument("--workers", type=int, default=None, metavar="K", help="start a local Dask cluster of K processes")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler to send the chunks to, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--chunk", type=int, default=None, metavar="V",
                   help=f"vehicles per chunk (default: {CHUNK}, and about 4 chunks per worker on a cluster)")
    p.add_argument("--json", action="store_true", help="print one JSON object (keys in the module docs)")
    p.add_argument("--out", default=None, metavar="DIR", help="write a run folder under DIR")


# ------------------------------------------------------------------------------------------- the draws

def draw_vehicles(n: int, spread: float, seed: int) -> np.ndarray:
    """(7, n) perturbations: m, kf, J_x, J_y, J_z drawn as :func:`sim_bridge.robustness.perturbations` draws."""
    return perturbation_array(perturbations(n, spread, seed))


def draw_motor_tau(n: int, spread: float, seed: int) -> tuple[float, ...]:
    """``n`` rotor time-constant changes, uniform in [-spread, spread], from their own stream [seed, 7] (the
    other draws stay what they are without them)."""
    return tuple(float(v) for v in np.random.default_rng([int(seed), 7]).uniform(-spread, spread, n))


def noise_seeds(seed: int, start: int, stop: int) -> list:
    """Vehicle i's measurement-noise seed: [seed, i] (independent of chunking)."""
    return [[int(seed), i] for i in range(start, stop)]


@dataclass(frozen=True)
class BatchJob:
    """Vehicles of an experiment ``case`` flown together by the batch simulator (:func:`fly_batch`)."""

    case: Case
    controller: str

    def __call__(self, pa: np.ndarray, seed: int, start: int, progress=None) -> BatchResult:
        return fly_batch(self.case, self.controller, pa, noise_seeds(seed, start, start + pa.shape[1]), progress)


@dataclass(frozen=True)
class MissionJob:
    """Vehicles flying a whole mission one by one, as launch flies it (:func:`fly_mission_draws`)."""

    mission: str
    controller: str
    profile: str | None = None
    motor_tau: tuple[float, ...] | None = None    # every vehicle's rotor time-constant change (rotor airframes)

    def __call__(self, pa: np.ndarray, seed: int, start: int, progress=None) -> BatchResult:
        tau = None if self.motor_tau is None else self.motor_tau[start:start + pa.shape[1]]
        return fly_mission_draws(self.mission, self.controller, pa, seed, start, self.profile, progress=progress,
                                 motor_tau=tau)


def fly_chunk(case: Case, controller: str, pa: np.ndarray, seed: int, start: int) -> BatchResult:
    """Vehicles start .. start + pa.shape[1] - 1 of a Monte Carlo (what one worker task flies)."""
    return BatchJob(case, controller)(pa, seed, start)


def _chunks(n: int, chunk: int) -> list[tuple[int, int]]:
    return [(i, min(i + chunk, n)) for i in range(0, n, chunk)]


def _run_chunk(job, pa: np.ndarray, seed: int, start: int) -> BatchResult:
    return job(pa, seed, start)


def simulate(job, pa: np.ndarray, seed: int, chunk: int, client=None, progress=None) -> BatchResult:
    """Every vehicle of ``pa`` (7, N) flown by ``job`` (:class:`BatchJob`, :class:`MissionJob`), in chunks: in this
    process, or as tasks of a Dask ``client``."""
    n = pa.shape[1]
    parts = _chunks(n, chunk)
    if client is None:
        out = []
        for a, b in parts:
            tick = (lambda k, m, a=a, b=b: progress(a + (b - a) * k / m, n)) if progress else None
            out.append(job(pa[:, a:b], seed, a, tick))
        return BatchResult.concatenate(out)
    from distributed import as_completed
    futures = [client.submit(_run_chunk, job, pa[:, a:b], seed, a, pure=False) for a, b in parts]
    size = {f.key: b - a for f, (a, b) in zip(futures, parts)}
    done = 0
    for f in as_completed(futures):
        done += size[f.key]
        if progress:
            progress(done, n)
    return BatchResult.concatenate(client.gather(futures))


# ------------------------------------------------------------------------------------------- the report

def _pct(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"p50": math.nan, "p95": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(values, 50)), "p95": float(np.percentile(values, 95)),
            "max": float(np.max(values))}


def summarize(result: BatchResult, pa: np.ndarray, tolerance: float, worst: int = WORST) -> dict:
    """Fractions and counts, IAE per axis at p50 / p95 / max over the stable vehicles, the worst draws
    (``tolerance``: the settled criterion's, for the per-axis fractions)."""
    n = len(result)
    st = result.stable
    iae = result.iae
    total = iae.sum(axis=1)                  # inf when diverged
    order = sorted(range(n), key=lambda i: (bool(st[i]), -float(total[i]), i))
    rows = []
    for i in order[:worst]:
        rows.append({"draw": int(i), "stable": bool(st[i]), "settled": bool(result.settled[i]),
                     "diverged": bool(result.diverged[i]), "on_ground": bool(result.on_ground[i]),
                     **{k: float(pa[j, i]) for j, k in enumerate(PERTURBED)},
                     "iae": {a: float(iae[i, k]) for k, a in enumerate(AXES)}})
    axis_ok = st[:, None] & (result.window_peak <= tolerance)
    return {"stable": float(st.mean()) if n else 0.0, "settled": float(result.settled.mean()) if n else 0.0,
            "settled_axis": {a: float(axis_ok[:, k].mean()) if n else 0.0 for k, a in enumerate(AXES)},
            "stable_count": int(st.sum()), "settled_count": int(result.settled.sum()),
            "diverged_count": int(result.diverged.sum()), "ground_count": int(result.on_ground.sum()),
            "iae": {a: _pct(iae[st, k]) for k, a in enumerate(AXES)}, "worst": rows,
            **({} if result.completed is None else {"completed": float(result.completed.mean()) if n else 0.0,
                                                     "completed_count": int(result.completed.sum())})}


def _f(v: float) -> str:
    """A figure in at most about 7 characters (IAE spans 0.01 to 1e5 m s over a Monte Carlo)."""
    if not math.isfinite(v):
        return "-"
    return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}" if abs(v) < 1e4 else f"{v:.3g}"


def format_table(report: dict) -> str:
    """The laws side by side: fractions, IAE p50 / p95 / max per axis; then each law's worst draws."""
    laws = list(report["controllers"])
    cw = 27
    head = f"{'':<20s}" + "".join(f"{LABELS[c]:>{cw}s}" for c in laws)
    what = (f"mission {report['mission']} (flown whole, one vehicle at a time)" if report.get("mission")
            else f"{report['experiment']} ({report.get('model', 'wire')} model)")
    title = (f"{what} on the {report['profile']} profile: {report['vehicles']} vehicles, m, kf, J "
             f"within \u00b1{report['spread'] * 100:g} %, seed {report['seed']}, {report['duration']:g} s")
    lines = [title, head, "-" * len(head)]
    keys = ("stable", "settled") + (("completed",) if "completed" in report["controllers"][laws[0]] else ())
    for key in keys:
        lines.append(f"{key:<20s}" + "".join(
            f"{report['controllers'][c][key] * 100:>{cw - 2}.1f} %" for c in laws))
    lines.append(f"{'settled x/y/z/psi':<20s}" + "".join(
        "/".join(f"{report['controllers'][c]['settled_axis'][a] * 100:.0f}" for a in AXES).rjust(cw - 2) + " %"
        for c in laws))
    for key in ("diverged_count", "ground_count"):
        lines.append(f"{key.replace('_count', ''):<20s}" + "".join(
            f"{report['controllers'][c][key]:>{cw}d}" for c in laws))
    for a in AXES:
        cells = []
        for c in laws:
            q = report["controllers"][c]["iae"][a]
            cells.append(f"{_f(q['p50'])} / {_f(q['p95'])} / {_f(q['max'])}".rjust(cw))
        lines.append(f"{'IAE ' + a + ' p50/p95/max':<20s}" + "".join(cells))
    crit = report["criteria"]
    lines.append(f"stable: no divergence, no ground contact, within {crit['bound']:g} m / rad over the last "
                 f"{crit['window']:g} s; settled: within {crit['tolerance']:g} there.  IAE (eq. 49, m s / rad s) "
                 "over the stable vehicles.")
    for c in laws:
        lines.append(f"worst draws, {LABELS[c]}:")
        for w in report["controllers"][c]["worst"]:
            verdict = "stable" if w["stable"] else ("diverged" if w["diverged"] else
                                                    "ground contact" if w["on_ground"] else "unstable")
            params = " ".join(f"{k} {w[k]:+.3f}" for k in PERTURBED)
            iae = " ".join(f"{a} {_f(w['iae'][a])}" for a in AXES)
            lines.append(f"  #{w['draw']:<6d} {verdict:<15s} {params}   IAE {iae}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------- output folder

def _check_out(root: str) -> pathlib.Path:
    """``--out`` must be (or be creatable in) a writable folder; checked before anything is flown."""
    from companion.cli import UsageError
    p = pathlib.Path(root)
    if p.exists() and not p.is_dir():
        raise UsageError(f"--out {root}: exists and is not a folder")
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"--out {root}: folder {probe} is not writable")
    return p


def _csv(results: dict[str, BatchResult], pa: np.ndarray) -> str:
    head = ["draw", "law", *PERTURBED, "stable", "settled", "diverged", "on_ground", "periods",
            *(f"iae_{a}" for a in AXES)]
    lines = [",".join(head)]
    for law, r in results.items():
        for i in range(len(r)):
            vals = [str(i), law, *(f"{pa[j, i]:.17g}" for j in range(len(PERTURBED))),
                    *(str(int(v)) for v in (r.stable[i], r.settled[i], r.diverged[i], r.on_ground[i])),
                    str(int(r.periods[i])), *(f"{v:.17g}" for v in r.iae[i])]
            lines.append(",".join(vals))
    return "\n".join(lines) + "\n"


def _histogram(results: dict[str, BatchResult], path: pathlib.Path, title: str) -> None:
    """IAE per axis over the stable vehicles, the laws overlaid, on log-spaced bins (a tumbling draw's IAE is
    thousands of times the typical one)."""
    from companion.plots import pyplot, save_figure
    plt = pyplot()
    from matplotlib.ticker import NullFormatter
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for k, (ax, a) in enumerate(zip(axes.flat, AXES)):
        values = {law: r.iae[r.stable, k] for law, r in results.items()}
        every = np.concatenate(list(values.values()))
        every = every[np.isfinite(every) & (every > 0)]
        if every.size:
            lo, hi = every.min(), every.max()
            bins = np.geomspace(lo, hi * (1 + 1e-9), 60) if hi > lo else 10
            for law, v in values.items():
                v = v[np.isfinite(v) & (v > 0)]
                if v.size:
                    ax.hist(v, bins=bins, alpha=0.5, label=f"{LABELS[law]} ({v.size})")
            if hi > lo:
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(f"IAE {a} ({'rad' if a == 'psi' else 'm'} s)")
        ax.set_ylabel("vehicles")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    save_figure(fig, path, title)


def write_folder(root: pathlib.Path, report: dict, results: dict[str, BatchResult], pa: np.ndarray) -> pathlib.Path:
    """The run folder, built under a temporary name beside its final one and renamed when complete."""
    from companion.plots import PlotsUnavailable
    from companion.runfolder import write_json
    root.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
    label = "".join(c if c.isalnum() or c in "-_." else "_" for c in
                    f"montecarlo-{report.get('mission') or report['experiment']}-{report['profile']}")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{label}.", suffix=".tmp", dir=root))
    try:
        write_json(tmp / "summary.json", report)
        (tmp / "draws.csv").write_text(_csv(results, pa))
        try:
            _histogram(results, tmp / "iae_histogram.png",
                       f"{report.get('mission') or report['experiment']} ({report['profile']}): IAE over "
                       f"{report['vehicles']} vehicles")
        except PlotsUnavailable as exc:
            print(f"adrc-sitl montecarlo: no histogram: {exc}", file=sys.stderr)
        os.chmod(tmp, 0o755)
        for i in range(1000):
            final = root / (f"{stamp}-{label}" if i == 0 else f"{stamp}-{label}-{i}")
            if final.exists():
                continue
            os.rename(tmp, final)
            return final
        raise RuntimeError(f"cannot name a run folder under {root}")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ------------------------------------------------------------------------------------------- the command

def _progress_bar(stream, law: str):
    t0 = time.perf_counter()

    def show(done: float, total: int) -> None:
        frac = min(max(done / total, 0.0), 1.0) if total else 1.0
        bar = "#" * int(frac * 30)
        stream.write(f"\r{law:<9s} [{bar:<30s}] {frac * 100:5.1f} % {int(done)}/{total} vehicles "
                     f"{time.perf_counter() - t0:6.1f} s")
        if frac >= 1.0:
            stream.write("\n")
        stream.flush()
    return show


def _client(args):
    from companion.cli import UsageError
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--workers / --scheduler need Dask: install the 'cluster' extra "
                         "(pip install 'adrc-sitl[cluster]')") from None
    if args.scheduler:
        try:
            return Client(args.scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {args.scheduler}: cannot connect: {exc}") from None
    # The nanny sets OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, ... = 1 in this process's environment to spawn its
    # workers, and leaves them set: every later child (a launch's vehicle and companion) would inherit them.
    # The workers have their environment; ours is put back.
    saved = dict(os.environ)
    try:
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return Client(cluster), cluster


def run(args) -> int:
    from companion.cli import UsageError, positive
    if args.vehicles < 1:
        raise UsageError(f"--vehicles: value {args.vehicles} out of range; allowed >= 1")
    if not 0 <= args.spread < 1:
        raise UsageError(f"--spread: value {args.spread} out of range; allowed [0, 1)")
    if not 0 <= args.tau_spread < 1:
        raise UsageError(f"--tau-spread: value {args.tau_spread} out of range; allowed [0, 1)")
    if args.tau_spread and args.mission is None:
        raise UsageError("--tau-spread: the batch simulator flies eq. (1)-(2); give --mission on a rotor airframe")
    if args.seed < 0:
        raise UsageError(f"--seed: value {args.seed} out of range; allowed >= 0")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: value {args.workers} out of range; allowed >= 1")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers and --scheduler exclude each other (a scheduler has its own workers)")
    if args.chunk is not None and args.chunk < 1:
        raise UsageError(f"--chunk: value {args.chunk} out of range; allowed >= 1")
    positive(args.duration, "--duration")
    root = _check_out(args.out) if args.out else None
    laws = CONTROLLER_KINDS if args.controller == "all" else (args.controller,)
    if args.mission is not None:
        if args.experiment is not None:
            raise UsageError("--mission and --experiment exclude each other (a mission names its experiment)")
        if args.model is not None:
            raise UsageError("--model: a mission is flown as launch flies it (the wire); --model is for --experiment")
        if args.duration is not None:
            raise UsageError("--duration: a mission's segments give its duration; --duration is for --experiment")
        plan = mission_plan(args.mission, None, args.profile)
        taus = None
        if args.tau_spread:
            if plan.vehicle.profile.airframe is None:
                raise UsageError(f"--tau-spread: profile {plan.profile} flies eq. (1)-(2), which has no rotor time "
                                 "constants; give a mission on a rotor airframe (profile x500)")
            taus = draw_motor_tau(args.vehicles, args.tau_spread, args.seed)
        jobs = {law: MissionJob(args.mission, law, args.profile, taus) for law in laws}
        criteria = Criteria()
        exp = plan.flight.experiment
        info = {"mode": "mission", "mission": plan.flight.mission.name, "model": "wire",
                "experiment": exp.name if exp is not None else None, "profile": plan.profile,
                "duration": plan.flight_time, "periods": int(round(plan.flight_time / plan.flight.control.T))}
    else:
        from sim_bridge.config import load_vehicle_config
        if args.profile and load_vehicle_config(args.profile).profile.airframe is not None:
            raise UsageError(f"--profile {args.profile}: the batch simulator flies eq. (1)-(2); a rotor airframe "
                             "flies whole missions (--mission)")
        model = args.model or "wire"
        case = case_for(args.experiment or "setpoint", args.profile or "paper", args.duration, model=model)
        for law in laws:
            try:
                case.check(law)
            except ValueError as exc:
                raise UsageError(f"--controller {law}: {exc}") from None
        jobs = {law: BatchJob(case, law) for law in laws}
        criteria = case.criteria
        info = {"mode": "batch", "mission": None, "model": model, "experiment": case.name, "profile": case.profile,
                "duration": case.duration, "periods": case.periods}
    pa = draw_vehicles(args.vehicles, args.spread, args.seed)
    distributed = bool(args.workers or args.scheduler)
    client = cluster = None
    if distributed:
        client, cluster = _client(args)
    n_workers = len(client.scheduler_info().get("workers", {})) if client is not None else 1
    chunk = args.chunk or min(CHUNK, args.vehicles if not distributed else
                              max(1, math.ceil(args.vehicles / (4 * max(n_workers, 1)))))
    results: dict[str, BatchResult] = {}
    timing: dict[str, dict] = {}
    try:
        for law in laws:
            bar = _progress_bar(sys.stderr, law) if sys.stderr.isatty() else None
            t0 = time.perf_counter()
            results[law] = simulate(jobs[law], pa, args.seed, chunk, client, bar)
            wall = time.perf_counter() - t0
            timing[law] = {"wall_s": wall, "vehicle_steps_per_s": args.vehicles * info["periods"] / wall}
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    report = {
        **info, "vehicles": args.vehicles, "spread": args.spread, "seed": args.seed,
        "criteria": {"window": criteria.window, "bound": criteria.bound, "tolerance": criteria.tolerance},
        "perturbed": list(PERTURBED) + (["motor_tau"] if args.tau_spread else []), "tau_spread": args.tau_spread,
        "controllers": {law: summarize(r, pa, criteria.tolerance) for law, r in results.items()},
        "run": {"backend": "scheduler" if args.scheduler else "local-cluster" if args.workers else "embedded",
                "workers": n_workers if distributed else None, "chunk": chunk, "timing": timing},
    }
    folder = write_folder(root, report, results, pa) if root is not None else None
    if args.json:
        from companion.runfolder import dumps
        print(dumps(report))
    else:
        print(format_table(report))
        if folder is not None:
            print(f"Run folder: {folder}")
    return 0


if __name__ == "__main__":
    from companion.cli import standalone_main
    sys.exit(standalone_main("montecarlo", sys.modules[__name__]))
