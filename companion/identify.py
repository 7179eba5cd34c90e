"""``adrc-sitl identify RUN_DIR|TLOG``: the inner loop's response from an excitation flight, as a model to design by.

An ``excite`` segment (:class:`companion.mission.Excite`) adds a multisine to the attitude set-point and to
the thrust command while the position loop holds the vehicle.  What any PX4 logs on the wire is enough to
see the inner loop's answer: the set-point and the attitude (ATTITUDE_TARGET and ATTITUDE in a telemetry
log; the run folder's ``flight.csv`` has both, and the vertical velocity).

Per axis, over the segment's last whole period of the signal (the DFT at the excited lines, exact for a
periodic excitation): the measured response H(jw_k) = Y(w_k) / U(w_k) at the axis's own lines, then a
low-order model fitted to it by least squares on log H (gain and phase weighed alike):

* roll and pitch: tilt / tilt set-point = K wn^2 / (s^2 + 2 zeta wn s + wn^2) e^{-s tau};
* thrust: vertical acceleration / U1 command = K / (T s + 1) e^{-s tau};
* yaw: as roll and pitch (when excited).

The fit's report (gain error in dB and phase error in degrees at every line) states how far the model is
from what was measured; the model's band (its gain range and delay range, the tuner's templates) covers
that error.  The model file is what ``tune auto --inner-loop MODEL.yaml`` reads
(:class:`companion.tuning.inner.InnerLoopModel`).
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

import numpy as np
import yaml

from companion.control.schema import ConfigError

__all__ = ["add_arguments", "run", "identify_rows", "fit_channel", "fit_response", "channels_of", "read_run_dir",
           "read_tlog"]

_COLS = ("t", "phi", "theta", "psi", "vz", "phi_d", "theta_d", "psi_d", "U1")


def _dft(x: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    return (x[None, :] * np.exp(-1j * w[:, None] * t[None, :])).sum(axis=1)


def _detrend(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x less its straight-line fit: the slow drift that is not periodic over the window leaks into the lowest
    lines otherwise (the position loop's own motion during the excitation)."""
    A = np.stack([np.ones_like(t), t], axis=1)
    coef = np.linalg.lstsq(A, x, rcond=None)[0]
    return x - A @ coef


def _model(p, w, order: int):
    s = 1j * w
    if order == 2:
        K, wn, zeta, tau = p
        H = K * wn * wn / (s * s + 2 * zeta * wn * s + wn * wn)
    else:
        K, Tc, tau = p
        H = K / (Tc * s + 1)
    return H * np.exp(-s * tau)


def fit_channel(w, H, order: int):
    """Least-squares fit of the low-order model to measured H at w: (params, model response)."""
    from scipy.optimize import least_squares
    w = np.asarray(w, float)
    H = np.asarray(H, complex)
    K0 = float(abs(H[0]))
    if order == 2:
        # crossing of -90 deg as the first guess of wn
        ph = np.unwrap(np.angle(H))
        i = int(np.argmin(np.abs(ph + math.pi / 2)))
        x0, lo, hi = [K0, float(w[i]), 0.7, 0.005], [0.05, 0.05, 0.05, 0.0], [20.0, 500.0, 5.0, 0.5]
    else:
        x0, lo, hi = [K0, 0.02, 0.005], [0.01, 1e-4, 0.0], [50.0, 5.0, 0.5]

    def resid(p):
        r = np.log(_model(p, w, order) / H)
        r = np.concatenate([r.real, np.angle(np.exp(1j * r.imag))])
        return r

    sol = least_squares(resid, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
    return sol.x, _model(sol.x, w, order)


def identify_rows(cols: dict, t0: float, period: float, lines: dict) -> dict:
    """The identification over one whole period of the signal, [t0, t0 + period): ``cols`` arrays (t, phi, ...),
    ``lines`` {axis: frequencies}.  Returns {axis: {w, H, params, model, gain_err_db, phase_err_deg}}."""
    t = cols["t"]
    sel = (t >= t0 - 1e-9) & (t < t0 + period - 1e-9)
    n = int(np.count_nonzero(sel))
    if n < 10:
        raise ConfigError("", "excite", f"only {n} samples in the excitation window [{t0:g}, {t0 + period:g}) s")
    tt = t[sel] - t0
    out = {}
    pairs = {"roll": ("phi_d", "phi"), "pitch": ("theta_d", "theta"), "yaw": ("psi_d", "psi"),
             "thrust": ("U1", "az")}
    if "thrust" in lines:
        vz = cols["vz"]
        if not np.all(np.isfinite(vz[sel])):
            raise ConfigError("", "thrust", "the record has no vertical velocity at every sample of the window "
                              "(a telemetry log without LOCAL_POSITION_NED or ODOMETRY there); leave thrust out")
        cols = dict(cols, az=np.gradient(vz, t))
    for axis, w in lines.items():
        w = np.asarray(w, float)
        if w.size == 0:
            continue
        u_name, y_name = pairs[axis]
        u = cols[u_name][sel]
        y = cols[y_name][sel]
        U = _dft(_detrend(u, tt), tt, w)
        Y = _dft(_detrend(y, tt), tt, w)
        out[axis] = fit_response(w, Y / U, 1 if axis == "thrust" else 2)
    return out


def fit_response(w, H, order: int) -> dict:
    """The fit of :func:`fit_channel` to a response H at w with its error per line, as :func:`channels_of` takes
    it: {w, H, params, order, model, gain_err_db, phase_err_deg}."""
    params, Hm = fit_channel(w, H, order)
    err = Hm / H
    return {"w": w, "H": H, "params": params, "order": order, "model": Hm,
            "gain_err_db": 20 * np.log10(np.abs(err)), "phase_err_deg": np.degrees(np.angle(err))}


def channels_of(result: dict) -> list[dict]:
    """InnerChannel mappings of an identification: the model normalized to H(0) = 1 with its gain as the b
    range, widened by the fit's largest gain error; the delay range widened by the largest phase error at the
    highest line (as a delay)."""
    out = []
    for axis, r in result.items():
        p = r["params"]
        g_err = float(np.max(np.abs(r["gain_err_db"]))) + 0.25
        ph_err = float(np.max(np.abs(r["phase_err_deg"]))) + 1.0
        d_extra = math.radians(ph_err) / float(np.max(r["w"]))
        if r["order"] == 2:
            K, wn, zeta, tau = (float(v) for v in p)
            num, den = [wn * wn], [1.0, 2 * zeta * wn, wn * wn]
        else:
            K, Tc, tau = (float(v) for v in p)
            num, den = [1.0], [Tc, 1.0]
        k = 10 ** (g_err / 20)
        out.append({"name": axis, "num": num, "den": den,
                    "delay": [max(tau - d_extra, 0.0), tau + d_extra], "b": [K / k, K * k]})
    return out


def read_run_dir(path: pathlib.Path):
    """(cols, excite segments [(t0, segment)]) from a run folder: plan.yaml's mission and flight.csv."""
    from companion.flightplan import flight_plan_from_run_plan, read_run_plan
    from companion.mission import Excite
    from companion.offboard.record import ROW_NAMES, read_flight_csv
    plan_path, csv_path = path / "plan.yaml", path / "flight.csv"
    for p in (plan_path, csv_path):
        if not p.exists():
            raise ConfigError(str(path), "", f"no {p.name}: not a run folder written by launch or adrc-sitl test")
    fp = flight_plan_from_run_plan(read_run_plan(plan_path), str(plan_path))
    rows = np.asarray(read_flight_csv(csv_path), float)
    if rows.ndim != 2 or rows.shape[0] < 10:
        raise ConfigError(str(csv_path), "", "too few rows to identify anything")
    cols = {name: rows[:, ROW_NAMES.index(name)] for name in ROW_NAMES}
    seg_col = cols["segment"].astype(int)
    found = []
    for i, seg in enumerate(fp.mission.segments):
        if isinstance(seg, Excite):
            idx = np.flatnonzero(seg_col == i)
            if idx.size:
                found.append((float(cols["t"][idx[0]]), seg))
    return cols, found


def read_tlog(path: pathlib.Path, window, hover: float | None = None, g: float = 9.8):
    """The columns of a telemetry log, paper frame, in the window (s of time_boot).  What a ground station logs
    from any PX4 (ATTITUDE_TARGET and ATTITUDE, LOCAL_POSITION_NED's vz), or what an offboard link logs
    (SET_ATTITUDE_TARGET and ODOMETRY), whichever pair has more samples, matched by the millisecond.  The
    normalized thrust becomes U1 = thrust g / MPC_THR_HOVER (``hover``, else the log's PARAM_VALUE)."""
    from pymavlink import mavutil
    from mavlink_defs import frames
    try:
        log = mavutil.mavlink_connection(str(path), dialect="common")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc.strerror}") from None
    gcs = {"sp": {}, "att": {}, "vz": {}}
    link = {"sp": {}, "att": {}, "vz": {}}
    while True:
        try:
            m = log.recv_match(type=["ATTITUDE_TARGET", "ATTITUDE", "LOCAL_POSITION_NED", "SET_ATTITUDE_TARGET",
                                     "ODOMETRY", "PARAM_VALUE"])
        except Exception as exc:       # a log cut short or not MAVLink at all
            raise ConfigError(str(path), "", f"not a readable telemetry log: {exc}") from None
        if m is None:
            break
        kind = m.get_type()
        if kind == "PARAM_VALUE":
            if m.param_id == "MPC_THR_HOVER" and hover is None:
                hover = float(m.param_value)
        elif kind in ("ATTITUDE_TARGET", "SET_ATTITUDE_TARGET"):
            r, p_, y = frames.quaternion_to_euler(m.q)
            (gcs if kind == "ATTITUDE_TARGET" else link)["sp"][m.time_boot_ms] = (r, -p_, -y, m.thrust)
        elif kind == "ATTITUDE":
            gcs["att"][m.time_boot_ms] = (m.roll, -m.pitch, -m.yaw)
        elif kind == "LOCAL_POSITION_NED":
            gcs["vz"][m.time_boot_ms] = -m.vz
        else:
            k = m.time_usec // 1000
            r, p_, y = frames.quaternion_to_euler(m.q)
            link["att"][k] = (r, -p_, -y)
            link["vz"][k] = -m.vz
    src = max((gcs, link), key=lambda d: len(set(d["sp"]) & set(d["att"])))
    keys = sorted(set(src["sp"]) & set(src["att"]))
    keys = [k for k in keys if window[0] <= k * 1e-3 < window[1]]
    if len(keys) < 10:
        raise ConfigError(str(path), "--window", f"fewer than 10 attitude set-point / attitude pairs in "
                          f"[{window[0]:g}, {window[1]:g}) s of time_boot")
    if hover is None or not hover > 0:
        raise ConfigError(str(path), "--hover", "the log has no MPC_THR_HOVER: give --hover")
    t = np.array(keys, float) * 1e-3
    a = np.array([src["att"][k] for k in keys])
    sp = np.array([src["sp"][k] for k in keys])
    a[:, 2] = np.unwrap(a[:, 2])
    sp[:, 2] = np.unwrap(sp[:, 2])
    vzs = np.array([src["vz"].get(k, np.nan) for k in keys])
    return {"t": t, "phi": a[:, 0], "theta": a[:, 1], "psi": a[:, 2], "phi_d": sp[:, 0], "theta_d": sp[:, 1],
            "psi_d": sp[:, 2], "U1": sp[:, 3] * g / hover, "vz": vzs}


# --------------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="RUN_DIR|TLOG", help="a run folder (plan.yaml + flight.csv) or a telemetry log")
    p.add_argument("--out", metavar="MODEL.yaml", help="write the model (tune auto --inner-loop MODEL.yaml)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--segment", type=int, metavar="N", help="the excite segment (1-based, of the mission's); "
                   "default: the last one flown")
    p.add_argument("--window", metavar="T0,T1", help="TLOG: the excitation's seconds of time_boot (one whole "
                   "period of the signal)")
    p.add_argument("--band", metavar="LO,HI", help="TLOG: the excited band, rad/s")
    p.add_argument("--lines", type=int, default=36, help="TLOG: lines of the excite segment flown (default 36)")
    p.add_argument("--axes", default="roll,pitch,thrust", help="TLOG: the excite segment's axes (default "
                   "roll,pitch,thrust)")
    p.add_argument("--hover", type=float, help="TLOG: MPC_THR_HOVER (default: the log's PARAM_VALUE)")


def _pair(text: str | None, flag: str):
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError("", flag, f"value {text!r}: give two numbers LO,HI") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError("", flag, f"value {text!r}: give LO < HI")
    return lo, hi


def run(args) -> int:
    from companion.mission import Excite
    src = pathlib.Path(args.source)
    if src.is_dir():
        cols, found = read_run_dir(src)
        if not found:
            raise ConfigError(str(src), "", "the flight has no excite segment that flew")
        if args.segment is not None:
            t0, seg = next(((t, s) for (t, s), i in zip(found, range(len(found))) if i + 1 == args.segment),
                           (None, None))
            if seg is None:
                raise ConfigError(str(src), "--segment", f"value {args.segment}: {len(found)} excite segment(s) flew")
        else:
            t0, seg = found[-1]
        t0 += seg.settle
        source = f"run folder {src}"
    elif src.exists():
        window = _pair(args.window, "--window")
        band = _pair(args.band, "--band")
        if window is None or band is None:
            raise ConfigError(str(src), "--window", "a telemetry log needs --window T0,T1 and --band LO,HI (the "
                              "excite segment's period and band)")
        cols = read_tlog(src, window, args.hover)
        try:
            seg = Excite(duration=window[1] - window[0], settle=0.0, band=band, lines=args.lines,
                         axes=tuple(a.strip() for a in args.axes.split(",")))
        except ConfigError as exc:
            raise ConfigError(str(src), exc.key, exc.problem) from None
        t0 = window[0]
        source = f"telemetry log {src}"
    else:
        raise ConfigError(str(src), "", "no such run folder or file")
    lines = {a: seg.frequencies(a) for a in seg.axes}
    res = identify_rows(cols, t0, seg.period, lines)
    channels = channels_of(res)
    report = {"source": source, "window": [t0, t0 + seg.period], "axes": {}}
    for axis, r in res.items():
        report["axes"][axis] = {
            "params": dict(zip(("K", "wn", "zeta", "delay") if r["order"] == 2 else ("K", "T", "delay"),
                               (float(v) for v in r["params"]))),
            "band": [float(r["w"].min()), float(r["w"].max())], "lines": int(r["w"].size),
            "max_gain_error_db": float(np.max(np.abs(r["gain_err_db"]))),
            "max_phase_error_deg": float(np.max(np.abs(r["phase_err_deg"])))}
    model = {"name": f"identified from {source}", "channels": channels}
    if args.out:
        out = pathlib.Path(args.out)
        head = "".join(f"# {axis}: max gain error {a['max_gain_error_db']:.2f} dB, max phase error "
                       f"{a['max_phase_error_deg']:.1f} deg over {a['band'][0]:.3g}-{a['band'][1]:.3g} rad/s\n"
                       for axis, a in report["axes"].items())
        try:
            out.write_text("# adrc-sitl identify: the inner loop's channels (tune auto --inner-loop this file)\n"
                           + head + yaml.safe_dump(model, sort_keys=False))
        except OSError as exc:
            raise ConfigError(str(out), "", f"cannot write: {exc.strerror}") from None
        report["out"] = str(out)
    report["model"] = model
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"identified from {source}, window {t0:.3f}-{t0 + seg.period:.3f} s")
    print(f"{'axis':8s} {'model':44s} {'lines':>5s} {'band rad/s':>12s} {'gain err dB':>11s} {'phase err':>9s}")
    for axis, a in report["axes"].items():
        p = a["params"]
        desc = (f"K {p['K']:.3f} wn {p['wn']:.2f} zeta {p['zeta']:.2f} delay {p['delay'] * 1e3:.1f} ms"
                if "wn" in p else f"K {p['K']:.3f} T {p['T'] * 1e3:.1f} ms delay {p['delay'] * 1e3:.1f} ms")
        print(f"{axis:8s} {desc:44s} {a['lines']:5d} {a['band'][0]:5.2f}-{a['band'][1]:<6.2f} "
              f"{a['max_gain_error_db']:11.2f} {a['max_phase_error_deg']:8.1f}°")
    if args.out:
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":    # pragma: no cover
    from companion.cli import standalone_main
    sys.exit(standalone_main("identify", sys.modules[__name__]))
