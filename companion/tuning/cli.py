"""``adrc-sitl tune``: ESO bandwidth (eq. 35-37), GPC 2-DOF model (eq. 32-34), QFT check (eq. 38-47), auto-tuning.

Sub-subcommands:

* ``eso --loop position|attitude [--json]``: the admissible omega_o interval;
  ``--json`` prints ``{"loop", "omega_o_min", "omega_o_max", "plants"}``.
* ``gpc --T --N --Nu --lam --alpha [--json]``: C(z^-1) and F_p(z^-1) of
  eq. (34) (``--json``: ``{"C": {"num", "den"}, "Fp": {"num", "den"}}``,
  coefficients in powers of z^-1, den[0] = 1).
* ``qft --loop position [--params FILE] [--json]``: margins of the loop
  against every bound and the tracking check, and the templates' spread per
  frequency; exit 1 if a bound is missed.
* ``auto --loop position|attitude --out FILE``: search the parameters and
  write a controller parameter file (the other loop is kept).

``--spec FILE|NAME`` replaces the paper's tuning specifications
(:mod:`companion.tuning.spec`; ``realistic`` is shipped: the realistic airframe's, with the limit
specifications of :mod:`companion.tuning.cascade`); ``--plot DIR`` writes the PNG figures
(Fig. 8-9 for ``eso``, Fig. 10-12 for ``qft``).  ``--input-gain inertia|MIN,MAX|none`` (``qft``,
``auto``) overrides both loops' ``qft.input_gain``: the plant gain b the templates sweep
(:mod:`companion.tuning.spec`).  Bad input (spec or
parameter files, values, an unreachable or infeasible specification) is one
line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
from dataclasses import replace

import numpy as np
import yaml

from companion.cli import UsageError
from companion.airframe import load_airframe
from companion.control.gpc import design_gpc
from companion.control.params import ControllerParams, GPCParams
from companion.control.portable import add_up
from companion.config import load_file, load_mapping, load_overrides, shipped_file
from companion.control.schema import ConfigError, build, to_mapping

from .autotune import Infeasible, autotune
from .cascade import attitude_side, cascade_frequencies, design_of, loop_templates
from .compare import check_loop, compare, design_metrics, limits_on, verdict
from .eso_select import select_omega_o
from .inner import check_tau_spread, inner_loop_model
from .qft import SPECS, spec_path
from .spec import LOOPS, OBJECTIVES, PLANT_MODELS, SPEC_DIR, check_range, load_spec

__all__ = ["add_arguments", "run", "gpc_json", "qft_report"]

PAPER_INTERVAL = {"position": (23.4, 66.5), "attitude": (37.5, 66.7)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="tune_command", metavar="STEP")
    sub.required = True

    def common(q, loop_default=None, plot=False):
        if loop_default is None:
            q.add_argument("--loop", choices=LOOPS, required=True, help="position (x, y, z) or attitude")
        else:
            q.add_argument("--loop", choices=LOOPS, default=loop_default, help=f"default: {loop_default}")
        q.add_argument("--spec", metavar="SPEC.yaml", help="tuning specifications (default: the paper's)")
        q.add_argument("--json", action="store_true", help="print one JSON object instead of text")
        if plot:
            q.add_argument("--plot", metavar="DIR", help="write the PNG figures into DIR")

    q = sub.add_parser("eso", help="ESO bandwidth interval, eq. (35)-(37)")
    common(q, plot=True)
    q.set_defaults(_tune=_run_eso)

    q = sub.add_parser("gpc", help="C(z^-1) and F_p(z^-1) of a GPC design, eq. (32)-(34)")
    q.add_argument("--loop", choices=LOOPS, default="position", help="defaults for the values below")
    q.add_argument("--T", type=float, help="sample time, s (default 0.005)")
    q.add_argument("--N", type=int, help="prediction horizon")
    q.add_argument("--Nu", type=int, help="control horizon")
    q.add_argument("--lam", type=float, help="control weighting lambda")
    q.add_argument("--alpha", type=float, help="softening factor")
    q.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    q.set_defaults(_tune=_run_gpc)

    q = sub.add_parser("qft", help="check a loop against the QFT bounds, eq. (38)-(47)")
    common(q, loop_default="position", plot=True)
    q.add_argument("--params", metavar="PARAMS.yaml", help="controller parameter file (default: the paper's)")
    q.add_argument("--model", choices=PLANT_MODELS, help="override the spec's plant model")
    _input_gain_argument(q)
    _inner_loop_arguments(q)
    q.set_defaults(_tune=_run_qft)

    q = sub.add_parser("auto", help="search parameters that meet every bound; write a parameter file")
    common(q)
    q.add_argument("--params", metavar="PARAMS.yaml", help="base parameter file (default: the paper's)")
    q.add_argument("--out", metavar="PARAMS.yaml", required=True, help="parameter file to write")
    q.add_argument("-v", "--verbose", action="store_true", help="report the search's progress on stderr")
    q.add_argument("--objective", choices=OBJECTIVES,
                   help="override the spec's search.objective: margin (largest worst-case margin), speed (smallest "
                        "step IAE), noise (smallest noise gain), disturbance (fastest observer)")
    q.add_argument("--law", choices=("adrc-gpc", "adrc", "pid"), default="adrc-gpc",
                   help="the law designed (default adrc-gpc: its GPC and ESO; adrc: omega_c and its own ESO omega_o; pid: "
                        "kp, ki, kd per axis), position loop; adrc and pid by robust stability (38) and the output "
                        "disturbance bound (40) on the same templates")
    _input_gain_argument(q)
    _inner_loop_arguments(q)
    q.set_defaults(_tune=_run_auto)


def _inner_loop_arguments(q) -> None:
    q.add_argument("--airframe", metavar="NAME|FILE", help="the airframe (companion/frames): its mass (+-20 %%) "
                   "and drag set the position plant")
    q.add_argument("--inner-loop", metavar="own|attitude|px4|MODEL.yaml", default=None,
                   help="what the position loop's commands go through: own (an ideal inner loop, the paper's), "
                        "attitude (the attitude loop of --params on the spec's attitude plant, its sampled closed "
                        "loop), px4 (PX4's attitude and rate loops on --airframe, linearized at hover), or a "
                        "model file")
    q.add_argument("--latency", metavar="S", type=_latency, default=0.0,
                   help="the age of the state the companion reads (an estimator's link, s): each channel of "
                        "--inner-loop then spans delays up to S more than its own, so the templates hold any "
                        "latency from 0 to S (default 0)")
    q.add_argument("--tau-spread", metavar="S", type=_spread, default=0.0,
                   help="with --inner-loop px4: the rotors' time constant in the templates at 1 - S, 1 and 1 + S "
                        "times the airframe's, as montecarlo --tau-spread draws it (default 0)")


def _require_attitude(args, why: str) -> None:
    """One line, exit 2, where ``why`` needs the attitude loop and --params is a file without one: a position-only
    file (what tune auto --loop position writes) would silently mean the paper's attitude loop there."""
    path = getattr(args, "params", None)
    if path and "attitude" not in load_mapping(path):
        raise ConfigError(str(path), "attitude", f"this file has no attitude loop, needed for {why} (give the "
                          "whole design, e.g. companion/airframes/realistic.yaml)")


def _cascade_on(spec) -> bool:
    return spec.cascade.ratio > 0 or spec.cascade.noise_command > 0


def _bounded(text: str, hi: float, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not 0.0 <= v <= hi:
        raise argparse.ArgumentTypeError(f"{text!r}: give {what}")
    return v


def _latency(text: str) -> float:
    return _bounded(text, 1.0, "seconds from 0 to 1")


def _spread(text: str) -> float:
    return _bounded(text, 0.9, "a fraction from 0 to 0.9")


def _with_airframe(args, spec):
    """The position plant of ``--airframe`` and the channels of ``--inner-loop`` in the spec (position loop)."""
    frame = getattr(args, "airframe", None)
    which = getattr(args, "inner_loop", None)
    latency, tau_spread = getattr(args, "latency", 0.0), getattr(args, "tau_spread", 0.0)
    check_tau_spread(which, tau_spread)
    if latency and which in (None, "own"):
        raise ConfigError("", "--latency", "needs --inner-loop px4 or a model: the latency joins its channels' delays")
    if frame is None and which is None:
        return spec
    plant = spec.position.plant
    if frame is not None:
        a = load_airframe(frame)
        kf = a.air_resistance if a.model == "eq2" else add_up(a.drag[:2]) / 2
        plant = replace(plant, m=(0.8 * a.mass, 1.2 * a.mass), kf=(0.8 * kf, 1.2 * kf))
    qft = spec.position.qft
    cascade = spec.cascade
    if which is not None and which != "own":
        attitude = None
        if which == "attitude":      # the attitude loop the position loop is designed beside (--params)
            _require_attitude(args, "--inner-loop attitude")
            own = _params(getattr(args, "params", None))
            attitude = (own.attitude, spec.attitude.plant, own.T)
        model = inner_loop_model(which, frame, tau_spread=tau_spread, attitude=attitude)
        plant = replace(plant, inner_loop=tuple(replace(ch, delay=(ch.delay[0], ch.delay[1] + latency))
                                                for ch in model.channels))
        # The inner loop is in the templates: they check the separation the cascade ratio stood for.  The
        # noise reaching the attitude command is the companion's own attitude loop's only with ``attitude``.
        qft = replace(qft, model="sampled")
        cascade = replace(cascade, ratio=0.0, noise_command=cascade.noise_command if which == "attitude" else 0.0)
    return replace(spec, position=replace(spec.position, plant=plant, qft=qft), cascade=cascade)


def _input_gain_argument(q) -> None:
    q.add_argument("--input-gain", metavar="inertia|MIN,MAX|none", type=parse_input_gain,
                   default=argparse.SUPPRESS,
                   help="the plant gain b the templates sweep, both loops (default: the spec's qft.input_gain): "
                        "inertia: b = m_nom / m, J_nom / J; MIN,MAX: a range; none: the plant set's b")


def parse_input_gain(text: str):
    """``--input-gain``: "inertia", "none" (None) or "MIN,MAX" -> a ``qft.input_gain`` value."""
    t = text.strip().lower()
    if t in ("inertia", "none"):
        return None if t == "none" else t
    try:
        lo, hi = (float(v) for v in t.split(","))
        check_range("--input-gain", (lo, hi), positive=True)
    except (ValueError, ConfigError) as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: give inertia, none or MIN,MAX (positive, MIN <= MAX)"
                                         ) from exc
    return (lo, hi)


def run(args) -> int:
    return int(args._tune(args) or 0)


# --------------------------------------------------------------------------------------------------
# helpers

def _spec(args):
    spec = load_spec(args.spec) if getattr(args, "spec", None) else load_spec()
    spec = _with_airframe(args, spec)
    if not hasattr(args, "input_gain"):
        return spec
    return replace(spec, **{name: replace(spec.loop(name), qft=replace(spec.loop(name).qft,
                                                                       input_gain=args.input_gain))
                            for name in LOOPS})


def _where(args) -> str:
    if not getattr(args, "spec", None):
        return "tuning spec (paper defaults)"
    return str(shipped_file(args.spec, SPEC_DIR, "tuning spec"))


def _reraise(args, exc: ConfigError):
    if exc.where:
        raise exc
    raise ConfigError(_where(args), exc.key, exc.problem) from None


def _params(path) -> ControllerParams:
    return load_file(ControllerParams, path) if path else ControllerParams()


def _check_nyquist(args, tuning, loop: str, T: float) -> None:
    nyq = math.pi / T
    for key in ("frequencies", "stability_frequencies"):
        for w in getattr(tuning.qft, key):
            if w > nyq * (1 + 1e-12):
                raise ConfigError(_where(args), f"{loop}.qft.{key}",
                                  f"frequency {w:g} rad/s is above the Nyquist frequency pi/T = {nyq:.4g} rad/s "
                                  f"(T = {T:g} s)")


def _interval(args, tuning, loop, b0=1.0):
    try:
        return select_omega_o(tuning, loop, b0)
    except ConfigError as exc:
        _reraise(args, exc)


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, allow_nan=False, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _num(x):
    """JSON-safe number: None for NaN and +-inf (e.g. no bound at the loop's phase)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _plot(args, make) -> int:
    from companion.plots import PlotsUnavailable
    try:
        paths = make(pathlib.Path(args.plot))
    except PlotsUnavailable as exc:
        print(f"adrc-sitl tune {args.tune_command}: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"wrote {p}", file=sys.stderr if args.json else sys.stdout)
    return 0


# --------------------------------------------------------------------------------------------------
# eso

def _run_eso(args) -> int:
    spec = _spec(args)
    tuning = spec.loop(args.loop)
    iv = _interval(args, tuning, args.loop)
    if args.json:
        _print_json(iv.as_json())
    else:
        crit = tuning.eso
        pl = tuning.plant
        ranges = f"kf in {list(pl.kf)}, " + (f"m in {list(pl.m)}" if args.loop == "position"
                                              else "J in " + ", ".join(str(list(r)) for r in pl.J))
        lo, hi = PAPER_INTERVAL[args.loop]
        lp, up = iv.lower_plant, iv.upper_plant
        name = "m" if args.loop == "position" else "J"
        print(f"ESO bandwidth, {args.loop} loop, eq. (36)-(37): {iv.plants} plants ({ranges}, b in {list(pl.b)}, "
              f"{pl.grid} values per range)")
        print(f"  (36) |20 lg|G_p|| <= {crit.m_p:g} dB on {list(crit.omega_p)} rad/s -> omega_o >= "
              f"{iv.omega_o_min:.3f}   (binding: kf={lp['kf']:g}, {name}={lp['inertia']:g} at w={lp['omega']:g})")
        print(f"  (37) 20 lg|G_n| <= {crit.m_n:g} dB on {list(crit.omega_n)} rad/s, G_n {crit.noise_model} -> "
              f"omega_o <= {iv.omega_o_max:.3f}   (binding: kf={up['kf']:g}, {name}={up['inertia']:g} at "
              f"w={up['omega']:g})")
        print(f"  admissible omega_o: [{iv.omega_o_min:.2f}, {iv.omega_o_max:.2f}] rad/s   (paper: [{lo}, {hi}])")
    if getattr(args, "plot", None):
        from .figures import eso_figures
        return _plot(args, lambda d: eso_figures(tuning, iv, d, args.loop))
    return 0


# --------------------------------------------------------------------------------------------------
# gpc

def gpc_json(design) -> dict:
    num, den = design.C
    fnum, fden = design.Fp
    return {"C": {"num": [float(v) for v in num], "den": [float(v) for v in den]},
            "Fp": {"num": [float(v) for v in fnum], "den": [float(v) for v in fden]}}


def _run_gpc(args) -> int:
    base = getattr(ControllerParams(), args.loop)
    T = ControllerParams().T if args.T is None else args.T
    try:
        build(ControllerParams, {"T": T}, "command line")
    except ConfigError as exc:
        raise UsageError(f"--T: {exc.problem}") from None
    values = {k: getattr(args, k) if getattr(args, k) is not None else getattr(base.gpc, k)
              for k in ("N", "Nu", "lam", "alpha")}
    try:
        g = build(GPCParams, values, "command line")
    except ConfigError as exc:
        raise UsageError(f"--{exc.key}: {exc.problem}") from None
    d = design_gpc(T, g.N, g.Nu, g.lam, g.alpha)
    if args.json:
        _print_json(gpc_json(d))
        return 0
    k, zero, pole = d.C_factored()
    f = d.Fp
    print(f"GPC design T={T:g} N={g.N} Nu={g.Nu} lambda={g.lam:g} alpha={g.alpha:g} (eq. (28), (32)-(34))")
    print(f"  C(z^-1)   = Q / T = {k:.6g} (1 - {zero:.6g} z^-1) / (1 + {pole:.6g} z^-1)      [eq. (43)]")
    print(f"  F_p(z^-1) = P / Q = {f[0][0]:.6g} / (1 - {-f[1][1]:.6g} z^-1)      [eq. (48)]")
    print("  (eq. (48) prints P z^-1 / Q: that z^-1 would delay the reference one sample; eq. (33) gives P / Q)")
    return 0


# --------------------------------------------------------------------------------------------------
# qft

def qft_report(chk, loop: str, params, iv, tuning) -> dict:
    freqs = []
    for i, w in enumerate(chk.omega):
        row = {"omega": float(w)}
        for s in (*SPECS, "tracking"):
            m = chk.margins[s][i]
            if not np.isfinite(m):
                continue
            entry = {"margin_db": float(m), "met": bool(m >= 0)}
            if s in chk.gain_margins:
                entry["gain_margin_db"] = _num(chk.gain_margins[s][i])
            row[s] = entry
        freqs.append(row)
    spec, w, m = chk.worst()
    return {"loop": loop, "model": chk.model, "plants": chk.plants,
            "omega_o_interval": [iv.omega_o_min, iv.omega_o_max],
            "template_omega_o": tuning.qft.template_omega_o,
            "templates": {"input_gain": _input_gain_setting(tuning.qft.input_gain), "b": list(chk.input_gain),
                          "omega": [float(x) for x in chk.omega], "spread_db": [float(x) for x in chk.spread_db],
                          "spread_deg": [float(x) for x in chk.spread_deg]},
            "params": {"omega_o": params.eso.omega_o, "N": params.gpc.N, "Nu": params.gpc.Nu,
                       "lam": params.gpc.lam, "alpha": params.gpc.alpha},
            "met": chk.met, "stable": chk.stable, "max_pole": chk.max_pole, "noise_gain": _num(chk.noise_gain),
            "worst": {"spec": spec, "omega": w, "margin_db": m}, "frequencies": freqs,
            "limits": {name: {"met": bool(np.all(lim.margin_db >= 0)), "worst_margin_db": lim.worst[1],
                              "worst_omega": lim.worst[0], **{k: _num(v) for k, v in lim.detail.items()},
                              "omega": [float(x) for x in lim.omega],
                              "margin_db": [_num(x) for x in lim.margin_db]}
                       for name, lim in chk.limits.items()}}


def _input_gain_setting(value):
    """A spec's ``qft.input_gain`` as JSON and text: null, "inertia" or [min, max]."""
    return list(value) if isinstance(value, tuple) else value


def _intervals(args, spec, params: ControllerParams) -> dict:
    """loop -> the admissible omega_o interval, for the loops the limit specifications need."""
    out = {}
    for name in LOOPS:
        iv = _interval(args, spec.loop(name), name, getattr(params, name).eso.b0)
        out[name] = (iv.omega_o_min, iv.omega_o_max)
    return out


def _check(args, spec, tuning, params: ControllerParams, loop: str):
    if loop == "position" and _cascade_on(spec):
        _require_attitude(args, "the cascade specifications (cascade.ratio, cascade.noise_command)")
    lp = getattr(params, loop)
    _check_nyquist(args, tuning, loop, params.T)
    iv = _interval(args, tuning, loop, lp.eso.b0)
    spec = replace(spec, **{loop: tuning})
    intervals = _intervals(args, spec, params) if limits_on(spec, loop) else {loop: (iv.omega_o_min, iv.omega_o_max)}
    d, tp, chk = check_loop(spec, params, loop, intervals)
    return lp, d, iv, tp, chk


def _print_check(chk, loop, lp, iv, tuning) -> None:
    q = tuning.qft
    print(f"QFT check, {loop} loop: omega_o={lp.eso.omega_o:g} N={lp.gpc.N} Nu={lp.gpc.Nu} lambda={lp.gpc.lam:g} "
          f"alpha={lp.gpc.alpha:g}")
    print(f"  templates: {chk.plants} plants, G_eq {chk.model}, GPC feeds back "
          f"{'y (eq. (28))' if lp.gpc.feedback == 'measurement' else 'the ESO estimate z1'}, omega_o "
          + (f"gridded over [{iv.omega_o_min:.2f}, {iv.omega_o_max:.2f}]" if q.template_omega_o == "interval"
             else f"fixed at {lp.eso.omega_o:g}"))
    lo, hi = chk.input_gain
    name = "m" if loop == "position" else "J"
    how = {None: "the plant set's", "inertia": f"b = {name}_nom / {name}, the vehicle's"}.get(q.input_gain,
                                                                                      "qft.input_gain")
    print(f"  plant gain b in [{lo:.4g}, {hi:.4g}] ({how}; the ESO assumes b0 = {lp.eso.b0:g}); template spread "
          "of the loop plant: max - min of 20 lg|P| (dB) and of arg P (deg)")
    print(f"  margins in dB (worst case over the template; < 0 = bound missed): W_s={q.W_s:g} (38), "
          "delta2 (40), delta3 (41), tracking (44)-(47)")
    print(f"  {'w rad/s':>9} {'stability':>10} {'output':>9} {'input':>9} {'tracking':>9}  {'tmpl dB':>8} "
          f"{'tmpl deg':>8}")
    for i, w in enumerate(chk.omega):
        cells = []
        for s in (*SPECS, "tracking"):
            m = chk.margins[s][i]
            cells.append(f"{m:9.2f}{'!' if m < 0 else ' '}" if np.isfinite(m) else f"{'-':>9} ")
        print(f"  {w:9.3g} " + " ".join(cells) + f"  {chk.spread_db[i]:8.4f} {chk.spread_deg[i]:8.3f}")
    _print_limits(chk)
    spec, w, m = chk.worst()
    print(f"  sampled closed loop: {'stable' if chk.stable else 'UNSTABLE'} for every template plant "
          f"(max |pole| {chk.max_pole:.5f}); noise gain max|u/n| = {chk.noise_gain:.4g}")
    verdict = "meets every bound" if chk.met else \
        "MISSES " + ", ".join(f"{s} at {x:g} rad/s ({v:.2f} dB)" for s, x, v in chk.failures())
    print(f"  worst margin {m:.2f} dB ({spec} at {w:g} rad/s): {verdict}")


def _print_limits(chk) -> None:
    """The limit specifications' rows (companion.tuning.cascade), when the spec turns them on."""
    for name, lim in chk.limits.items():
        w, m = lim.worst
        d = lim.detail
        mark = "" if m >= 0 else "!"
        if name == "actuator":
            print(f"  actuator limit: peak command max|R u/r| {d['peak_command']:.4g} at {d['at']:.3g} rad/s "
                  f"<= u_max {d['u_max']:g}: worst margin {m:.2f} dB{mark}")
        elif name == "cascade":
            print(f"  cascade: attitude crossover {d['attitude_crossover']:.3g} rad/s / position crossover "
                  f"{d['position_crossover']:.3g} rad/s = {d['achieved_ratio']:.3g} >= {d['ratio']:g}: "
                  f"margin {m:.2f} dB{mark}")
        else:
            print(f"  noise to command: max|u_att / n_pos| {d['peak_gain']:.4g} (rad/s^2)/m at {d['at']:.3g} rad/s "
                  f"<= {d['cap']:g}: worst margin {m:.2f} dB at {w:.3g} rad/s{mark}")


def _run_qft(args) -> int:
    spec = _spec(args)
    tuning = spec.loop(args.loop)
    if args.model:
        tuning = replace(tuning, qft=replace(tuning.qft, model=args.model))
    params = _params(args.params)
    lp, d, iv, tp, chk = _check(args, spec, tuning, params, args.loop)
    if args.json:
        _print_json(qft_report(chk, args.loop, lp, iv, tuning))
    else:
        _print_check(chk, args.loop, lp, iv, tuning)
    rc = 0 if chk.met else 1
    if getattr(args, "plot", None):
        from .figures import qft_figures
        rc = max(rc, _plot(args, lambda dd: qft_figures(tuning, d, lp, iv, params.T, dd, args.loop)))
    return rc


# --------------------------------------------------------------------------------------------------
# auto

def _write_params(path: pathlib.Path, params: ControllerParams, loop: str, header: str) -> None:
    """Write the tuned loop's block as a partial parameter file, atomically (nothing half-written), and check
    that it applies over ``params`` without changing them (so it gives exactly the tuned loop over any base).

    Not written, since they are not the design's: the law (``controller``: the mission or ``--controller``
    chooses it), the angles of eq. (4) (``thrust_angles``: an experiment's ``readings.angles``), the GPC's
    ``preview`` and ADRC's and PID's ``feedforward`` (whether the reference is known ahead and used: the
    mission's, or an experiment's reading), and the ``external_observer`` beside the loop (it feeds nothing
    back).  ADRC's ``omega_o`` is left out when it is null (the loop's ESO, the default), so files from before it
    existed stay as they were."""
    from companion.runfolder import atomic_write_text, check_writable
    check_writable("--out", path)
    block = {k: v for k, v in to_mapping(getattr(params, loop)).items()
             if k not in ("controller", "thrust_angles", "feedforward", "external_observer")}
    block["gpc"] = {k: v for k, v in block["gpc"].items() if k != "preview"}
    if block["adrc"].get("omega_o", 0.0) is None:
        del block["adrc"]["omega_o"]          # ADRC on the loop's ESO: the default, left out
    text = header + yaml.safe_dump({"T": params.T, loop: block}, sort_keys=False)

    def loads_back(tmp):
        if load_overrides(ControllerParams, tmp).apply(params) != params:
            raise RuntimeError("the written parameter file does not load back unchanged")

    atomic_write_text(path, text, check=loads_back)


_METRIC_ROWS = (("worst_margin_db", "worst QFT margin, dB", "{:.3f}"),
                ("worst_margin_b_db", "  with b uncertain, dB", "{:.3f}"),
                ("step_iae", "predicted step IAE (49)", "{:.4f}"),
                ("noise_gain", "noise gain max|u/n|", "{:.4g}"),
                ("noise_command", "noise to command, (rad/s^2)/m", "{:.4g}"))


def _comparison(args, spec, base: ControllerParams, out: ControllerParams, out_intervals: dict, out_check) -> dict:
    """The tuned loop beside the base's (companion.tuning.compare), judged on the limits tune auto constrains it by;
    the tuned loop's intervals and full check are the caller's."""
    limits = ("actuator",) if args.loop == "attitude" else None
    bm = design_metrics(spec, base, args.loop, _intervals(args, spec, base), limits)
    tm = design_metrics(spec, out, args.loop, out_intervals, limits, check=out_check)
    rows = compare(bm, tm)
    return {"base": bm.as_json(), "tuned": tm.as_json(), "metrics": rows, "verdict": verdict(rows, bm.met)}


def _print_comparison(cmp: dict) -> None:
    print("  the tuned design beside the base (worst case over the templates; b uncertain: "
          "b = m_nom / m, J_nom / J):")
    print(f"  {'metric':<31} {'base':>10} {'tuned':>10}  better")
    for key, label, fmt in _METRIC_ROWS:
        r = cmp["metrics"][key]
        cells = [f"{fmt.format(v):>10}" if v is not None else f"{'-':>10}" for v in (r["base"], r["tuned"])]
        print(f"  {label:<31} {cells[0]} {cells[1]}  {r['better']}")
    for name in ("base", "tuned"):
        m = cmp[name]
        print(f"  {name}: {'meets' if m['met'] else 'MISSES'} the specification (worst {m['worst']['spec']} at "
              f"{m['worst']['omega']:.3g} rad/s), {'meets' if m['met_b'] else 'MISSES'} it with b uncertain "
              f"(worst {m['worst_b']['spec']} at {m['worst_b']['omega']:.3g} rad/s)")
    print(f"  verdict: the tuned design is {cmp['verdict']}")


def _run_law(args, spec, base: ControllerParams) -> int:
    """tune auto --law adrc|pid (:mod:`companion.tuning.lawdesign`): the design meeting the bounds, else the one
    closest to them, written either way and reported (exit 1 when it misses them)."""
    from .lawdesign import design_adrc, design_pid
    if args.loop != "position":
        raise UsageError(f"--law {args.law}: designs the position loop; give --loop position")
    inner = bool(spec.position.plant.inner_loop)
    try:
        if args.law == "adrc":
            d = design_adrc(spec.position, base.position, base.T)
            pos = replace(base.position, adrc=replace(base.position.adrc, **d.params))
        else:
            d = design_pid(spec.position, base.T, inner)
            from companion.control.params import PIDGains
            pid = replace(base.position.pid, **{ax: PIDGains(**g) for ax, g in d.params.items()})
            pos = replace(base.position, pid=pid)
    except ValueError as exc:
        raise ConfigError(_where(args), "", f"infeasible tuning: {exc}") from None
    out = replace(base, position=pos)
    verdict_ = "meets robust stability (38) and the output disturbance bound (40)" if d.met else \
        "MISSES the bounds: the closest candidate"
    header = (f"# adrc-sitl tune auto --loop position --law {args.law}: {verdict_} on every template "
              f"({d.candidates} candidates)\n" +
              "".join(f"#   {g}: |T|/W_s {m['T/W_s']:.3f}, |S|/delta2 {m['S/delta2']:.3f}, max |pole| "
                      f"{m['max_pole']:.5f}, IAE {d.step_iae[g]:.4f}\n" for g, m in d.margins.items()))
    _write_params(pathlib.Path(args.out), out, "position", header)
    if args.json:
        _print_json({"loop": "position", "law": args.law, "out": str(args.out), "met": d.met, "params": d.params,
                     "margins": d.margins, "step_iae": d.step_iae, "candidates": d.candidates})
    else:
        print(f"tuned {args.law} ({d.candidates} candidates): " + ", ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" if not isinstance(v, dict) else f"{k}: " + " ".join(f"{a}={b:.4g}" for a, b in v.items())
            for k, v in d.params.items()))
        print(f"  {'axes':6s} {'|T|/W_s':>8s} {'|S|/d2':>8s} {'max|pole|':>10s} {'IAE':>8s}")
        for g, m in d.margins.items():
            print(f"  {g:6s} {m['T/W_s']:8.3f} {m['S/delta2']:8.3f} {m['max_pole']:10.5f} {d.step_iae[g]:8.4f}")
        print(("  meets every bound" if d.met else "  MISSES the bounds (ratios above 1): the closest design") +
              f"\nwrote {args.out}")
    return 0 if d.met else 1


def _run_auto(args) -> int:
    from companion.runfolder import check_writable
    check_writable("--out", args.out)          # before the search, not after it
    spec = _spec(args)
    if getattr(args, "law", "adrc-gpc") != "adrc-gpc":
        _check_nyquist(args, spec.loop(args.loop), args.loop, _params(args.params).T)
        return _run_law(args, spec, _params(args.params))
    tuning = spec.loop(args.loop)
    if getattr(args, "objective", None):
        tuning = replace(tuning, search=replace(tuning.search, objective=args.objective))
        spec = replace(spec, **{args.loop: tuning})
    base = _params(args.params)
    _check_nyquist(args, tuning, args.loop, base.T)
    progress = (lambda msg: print(msg, file=sys.stderr)) if args.verbose else None
    cas = spec.cascade
    att = None
    if args.loop == "position" and _cascade_on(spec):
        _require_attitude(args, "the cascade specifications (cascade.ratio, cascade.noise_command)")
        # The inner loop is designed first: the position loop is searched against the given attitude loop.
        w = cascade_frequencies(base.T, cas.points)
        iv_att = _interval(args, spec.attitude, "attitude", base.attitude.eso.b0)
        att = attitude_side(design_of(base.attitude, base.T),
                            loop_templates(spec.attitude, base.attitude, (iv_att.omega_o_min, iv_att.omega_o_max),
                                           base.T, w))
    try:
        res = autotune(tuning, getattr(base, args.loop), base.T, args.loop, progress=progress, cascade=cas,
                       attitude=att)
        out = replace(base, **{args.loop: res.params})
        chk = res.check
        out_intervals = _intervals(args, spec, out)
        _, _, full = check_loop(spec, out, args.loop, out_intervals)
        chk.limits = full.limits
        if args.loop == "attitude":
            # The inner loop is designed first: the cascade specifications bind when the position loop is tuned
            # against it (and tune qft checks the pair).
            chk.limits = {k: v for k, v in chk.limits.items() if k == "actuator"}
    except ConfigError as exc:
        _reraise(args, exc)
    except Infeasible as exc:
        raise ConfigError(_where(args), "", f"infeasible tuning: {exc}") from None
    if not chk.met:
        name, w, m = chk.worst()
        raise ConfigError(_where(args), spec_path(args.loop, name),
                          f"infeasible tuning: the tuned design misses {name} at {w:.4g} rad/s ({m:.2f} dB)")
    spec_, w, m = chk.worst()
    g = res.params.gpc
    header = (f"# adrc-sitl tune auto --loop {args.loop}: objective {chk.extra['objective']}, every QFT bound met "
              f"(worst margin {m:.3f} dB, {spec_} at {w:g} rad/s),\n"
              f"# predicted step IAE {chk.extra['step_iae']:.4f} (base {chk.extra['base_step_iae']:.4f}), "
              f"noise gain {chk.noise_gain:.4g} (base {chk.extra['base_noise_gain']:.4g}).\n"
              f"# Only the {args.loop} loop: a partial parameter file, applied over the mission's (and, here, the "
              f"base's) parameters.\n")
    _write_params(pathlib.Path(args.out), out, args.loop, header)
    cmp = _comparison(args, spec, base, out, out_intervals, full)
    if args.json:
        _print_json({"loop": args.loop, "out": str(args.out), "params": to_mapping(res.params), "met": chk.met,
                     "worst": {"spec": spec_, "omega": w, "margin_db": m}, "objective": chk.extra["objective"],
                     "step_iae": chk.extra["step_iae"], "base_step_iae": chk.extra["base_step_iae"],
                     "noise_gain": chk.noise_gain, "base_noise_gain": chk.extra["base_noise_gain"],
                     "base_kept": chk.extra["base_kept"], "candidates": res.candidates, "seconds": res.seconds,
                     "comparison": cmp})
        return 0
    lp = res.params
    print(f"tuned {args.loop} loop ({res.candidates} candidates, {res.seconds:.1f} s, objective "
          f"{chk.extra['objective']}): omega_o={lp.eso.omega_o:g} N={g.N} Nu={g.Nu} lambda={g.lam:.6g} "
          f"alpha={g.alpha:.6g}" + ("  (the base parameters: no searched design is better)"
                                    if chk.extra["base_kept"] else ""))
    _print_check(chk, args.loop, lp, res.interval, tuning)
    print(f"  predicted step IAE {chk.extra['step_iae']:.4f} (base {chk.extra['base_step_iae']:.4f}, cap "
          f"{chk.extra['step_iae_cap']:.4g}); noise gain {chk.noise_gain:.4g} (cap {chk.extra['noise_gain_cap']:.4g})")
    _print_comparison(cmp)
    print(f"wrote {args.out}")
    return 0
