"""Start the bundled vehicle and the companion, fly a mission, show the results, write a run folder.

``adrc-sitl launch [--mission NAME|FILE] [--controller ...] [--profile paper|realistic]
[--realtime] [--json]`` runs ``adrc-sitl vehicle`` and ``adrc-sitl companion`` as two OS
processes linked by MAVLink 2 over UDP on 127.0.0.1, streams a one-line live status, prints
the results table (IAE of eq. (49) per axis beside the paper's Tables 2-4 where the mission
is one of its experiments, peak error, time in offboard) and writes
``runs/<timestamp>-<mission>/``: ``vehicle.tlog`` and ``companion.tlog`` (both sides'
MAVLink traffic, readable by pymavlink's mavlogdump.py), ``flight.csv`` (reference, state,
commands per control period), PNG plots, the generated ``vehicle.yaml``, both processes'
logs and ``summary.json``.  With no arguments it flies the paper's circle experiment in
lockstep.

A mission that is one of the paper's experiments gives the vehicle its conditions (initial
state, noise, perturbation, disturbance, seed) through the generated ``--config`` file, and
both loops use the same law, as in the paper's comparisons.

Exit codes: 0 completed; the companion's own code when it ended the flight (1 failed,
3 feedback lost, 4 taken over, 5 refused); 2 bad input or the vehicle would not start;
6 the vehicle process ended during the flight; 7 the companion process crashed or was
killed; 124 timeout; 130 interrupted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace

import yaml

from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.control.schema import load_file, to_mapping
from companion.experiment import AXES, LABELS
from companion.mission import PROFILES, Pose, Timeline, load_mission, mission_experiment, mission_path
from companion.runfolder import dumps
from companion.offboard import EXIT_CODES, ROW_NAMES, error_metrics, flight_metrics, resolve_controller_params
from mavlink_defs.connection import free_udp_port

__all__ = ["add_arguments", "run", "LaunchSpec", "prepare", "launch", "format_table", "read_flight_csv",
           "EXIT_VEHICLE_DIED", "EXIT_COMPANION_DIED", "EXIT_TIMEOUT", "LAUNCH_EXIT_CODES"]

EXIT_VEHICLE_DIED, EXIT_COMPANION_DIED, EXIT_TIMEOUT = 6, 7, 124
LAUNCH_EXIT_CODES = dict(EXIT_CODES)
LAUNCH_EXIT_CODES.update({2: "bad input, or the vehicle would not start", EXIT_VEHICLE_DIED: "vehicle process ended",
                          EXIT_COMPANION_DIED: "companion process crashed or was killed", EXIT_TIMEOUT: "timeout"})
READY_TIMEOUT = 30.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", default="circle", metavar="NAME|FILE",
                   help="a shipped mission (setpoint, disturbance, circle, square) or a mission .yaml "
                        "(default: circle, the paper's Table 4 experiment)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="control law (default: the mission's)")
    p.add_argument("--params", metavar="PARAMS.yaml", help="controller parameter file (e.g. from 'tune auto')")
    p.add_argument("--profile", choices=PROFILES, help="vehicle profile (default: the mission's)")
    p.add_argument("--realtime", action="store_true", help="pace by the wall clock instead of lockstep")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout instead of the table")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folders (default: ./runs)")
    p.add_argument("--gcs-url", default="udpout:127.0.0.1:14550", metavar="URL",
                   help="the vehicle's ground-station link (default: udpout:127.0.0.1:14550, where QGC listens)")
    p.add_argument("--instance", type=int, default=0, metavar="N", help="vehicle instance (system id N+1)")
    p.add_argument("--seed", type=int, help="noise seed (default: the experiment's)")
    p.add_argument("--vehicle-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter (PX4 name) at start, e.g. COM_OF_LOSS_T=0.5 (repeatable)")
    p.add_argument("--timeout", type=float, metavar="S", help="wall-clock limit for the whole run")
    p.add_argument("--feedback-timeout", type=float, default=None, metavar="S",
                   help="companion: seconds without state before it stops streaming")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


# --------------------------------------------------------------------------- preparation

class LaunchSpec:
    """Everything validated before a process starts or a folder is made."""

    def __init__(self, args):
        from companion.cli import UsageError
        from mavlink_defs.connection import EndpointError, parse_url
        self.mission_file = mission_path(args.mission)
        self.mission = load_mission(args.mission)
        self.experiment = mission_experiment(self.mission)
        file_params = load_file(ControllerParams, args.params) if args.params else None
        self.controller = args.controller or self.mission.controller
        params = resolve_controller_params(self.mission, file_params, self.controller)
        self.profile = args.profile or self.mission.profile
        if file_params is None and self.mission.control is None:
            # No tuning given: the vehicle flies its airframe's attitude loop (its profile's).
            from sim_bridge.config import load_vehicle_config
            airframe = load_vehicle_config(self.profile).attitude
            params = replace(params, attitude=replace(airframe, controller=params.attitude.controller))
        if self.experiment is not None:
            # Both loops use one law, as in the paper's comparisons (and the in-process runner).
            params = replace(params, attitude=replace(params.attitude, controller=self.controller))
        self.params = params
        self.realtime = bool(args.realtime)
        try:
            self.gcs_url = str(parse_url(args.gcs_url, "--gcs-url"))
        except EndpointError as exc:
            raise UsageError(str(exc)) from None
        if args.instance is not None and not 0 <= args.instance <= 250:
            raise UsageError(f"--instance: value {args.instance} out of range; allowed 0..250")
        self.instance = args.instance
        self.seed = args.seed if args.seed is not None else (self.experiment.seed if self.experiment else None)
        if self.seed is not None and self.seed < 0:
            raise UsageError(f"--seed: value {self.seed} out of range; allowed >= 0")
        self.vehicle_params = _vehicle_params(args.vehicle_param)
        if args.timeout is not None and not args.timeout > 0:
            raise UsageError(f"--timeout: value {args.timeout} out of range; allowed > 0")
        if args.feedback_timeout is not None and not args.feedback_timeout > 0:
            raise UsageError(f"--feedback-timeout: value {args.feedback_timeout} out of range; allowed > 0")
        self.feedback_timeout = args.feedback_timeout
        self.out = pathlib.Path(args.out)
        self.plots = not args.no_plots
        self.json = bool(args.json)
        start = (self.experiment.initial_position if self.experiment is not None else (0.0, 0.0, 0.0))
        self.flight_time = Timeline(self.mission, Pose(*start, 0.0), self.experiment).max_total()
        if args.timeout is not None:
            self.timeout = args.timeout
        else:
            # Lockstep runs at tens of times real time; allow real time plus start-up either way.
            self.timeout = 60.0 + self.flight_time * (1.5 if self.realtime else 1.0)
        self.vehicle_config = self._vehicle_config()

    def _vehicle_config(self) -> dict:
        """The generated vehicle --config: the experiment's vehicle conditions and the given parameters.

        The attitude law and its parameters reach the vehicle through ``--params`` (the same
        controller parameter file the companion uses).
        """
        cfg: dict = {"name": self.mission.name}
        exp = self.experiment
        if exp is not None:
            cfg["conditions"] = {"initial_position": list(exp.initial_position),
                                 "initial_attitude": list(exp.initial_attitude),
                                 "vehicle": to_mapping(exp.vehicle), "perturbation": to_mapping(exp.perturbation),
                                 "disturbance": to_mapping(exp.disturbance), "noise": to_mapping(exp.noise),
                                 "physics_dt": exp.physics_dt}
        if self.seed is not None:
            cfg.setdefault("conditions", {})["seed"] = int(self.seed)
        if self.vehicle_params:
            cfg["params"] = dict(self.vehicle_params)
        return cfg


def _vehicle_params(items) -> dict:
    """``NAME=VALUE`` strings -> {name: value}, each checked against the vehicle's parameter table."""
    from companion.cli import UsageError
    from sim_bridge.params import ParamStore
    store = ParamStore()
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().upper()
        try:
            value = float(text)
        except ValueError:
            value = None
        if not sep or value is None:
            raise UsageError(f"--vehicle-param {item!r}: expected NAME=NUMBER")
        if value.is_integer():
            value = int(value)
        err = store.check(name, value)
        if err:
            raise UsageError(f"--vehicle-param {name}: {err}")
        out[name] = value
    return out




def _cli(module: str) -> list[str]:
    """Run one subcommand's module directly (``python -m sim_bridge.cli`` = ``adrc-sitl vehicle``):
    the same arguments and exit codes, without importing every other subcommand."""
    return [sys.executable, "-m", module]


# --------------------------------------------------------------------------- processes

class _Proc:
    """A child process whose stdout/stderr are pumped by threads into a log (and callbacks)."""

    def __init__(self, name: str, argv: list[str], log_path: pathlib.Path, on_stdout=None, on_stderr=None):
        self.name = name
        self.argv = argv
        self.log = open(log_path, "w", buffering=1)
        self.lock = threading.Lock()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                  env=env, start_new_session=True, text=True, bufsize=1)
        self.pid = self.p.pid
        self.threads = [threading.Thread(target=self._pump, args=(self.p.stdout, on_stdout, "out"), daemon=True),
                        threading.Thread(target=self._pump, args=(self.p.stderr, on_stderr, "err"), daemon=True)]
        for t in self.threads:
            t.start()

    def _pump(self, stream, callback, tag) -> None:
        for line in stream:
            with self.lock:
                if not self.log.closed:
                    self.log.write(f"[{tag}] {line}")
            if callback is not None:
                try:
                    callback(line.rstrip("\n"))
                except Exception:
                    pass

    def poll(self):
        return self.p.poll()

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``grace`` seconds; returns the exit code."""
        if self.p.poll() is None:
            try:
                self.p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(grace)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        return self.p.returncode

    def close(self) -> None:
        for t in self.threads:
            t.join(timeout=2.0)
        with self.lock:
            self.log.close()


class _Status:
    """The one-line live status, from the companion's STATUS lines."""

    def __init__(self, stream, enabled: bool):
        self.stream = stream
        self.enabled = enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.last = 0.0
        self.width = 0
        self.lock = threading.Lock()

    def show(self, st: dict, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and not self.tty and (now - self.last < 2.0 or st.get("phase") != "mission"):
            return
        self.last = now
        parts = [f"{st.get('phase', '?'):8s}"]
        if "t" in st:
            parts.append(f"t {st['t']:7.2f} s")
        if "segment" in st:
            parts.append(f"segment {st['segment']}")
        if "error" in st:
            parts.append(f"|e| {st['error']:.3f} m")
        if st.get("mode"):
            parts.append(f"{st['mode']}{' armed' if st.get('armed') else ''}")
        line = "  ".join(parts)
        with self.lock:
            if self.tty:
                self.stream.write("\r" + line.ljust(self.width))
                self.width = len(line)
            else:
                self.stream.write(line + "\n")
            self.stream.flush()

    def event(self, text: str) -> None:
        with self.lock:
            if self.tty and self.width:
                self.stream.write("\r" + " " * self.width + "\r")
                self.width = 0
            self.stream.write(text + "\n")
            self.stream.flush()

    def end(self) -> None:
        with self.lock:
            if self.tty and self.width:
                self.stream.write("\n")
                self.width = 0
            self.stream.flush()


def launch(spec: LaunchSpec, run_dir: pathlib.Path, err=sys.stderr) -> dict:
    """Run both processes for ``spec`` into ``run_dir``; returns the summary (also written as summary.json)."""
    from companion.runfolder import atomic_write_text, write_json
    t_launch = time.time()
    status = _Status(err, enabled=True)
    files = {"vehicle_config": "vehicle.yaml", "mission": "mission.yaml", "params": "params.yaml",
             "vehicle_tlog": "vehicle.tlog", "companion_tlog": "companion.tlog", "csv": "flight.csv",
             "vehicle_log": "vehicle.log", "companion_log": "companion.log", "summary": "summary.json",
             "truth": "truth.csv"}
    atomic_write_text(run_dir / files["vehicle_config"], yaml.safe_dump(spec.vehicle_config, sort_keys=False))
    atomic_write_text(run_dir / files["mission"], spec.mission_file.read_text())
    atomic_write_text(run_dir / files["params"], yaml.safe_dump(to_mapping(spec.params), sort_keys=False))
    port = free_udp_port()
    vargv = _cli("sim_bridge.cli") + ["--instance", str(spec.instance), "--profile", spec.profile,
                      "--realtime" if spec.realtime else "--lockstep", "--config", str(run_dir / "vehicle.yaml"),
                      "--offboard-url", f"udpout:127.0.0.1:{port}", "--gcs-url", spec.gcs_url,
                      "--tlog", str(run_dir / files["vehicle_tlog"]), "--truth-csv", str(run_dir / files["truth"])]
    if spec.seed is not None:
        vargv += ["--seed", str(spec.seed)]
    vargv += ["--params", str(run_dir / files["params"])]
    cargv = _cli("companion.offboard_cli") + ["--connect", f"udpin:127.0.0.1:{port}", "--mission", str(spec.mission_file.resolve()),
                      "--controller", spec.controller, "--params", str(run_dir / files["params"]),
                      "--tlog", str(run_dir / files["companion_tlog"]), "--csv", str(run_dir / files["csv"]),
                      "--result", str(run_dir / "companion.json"), "--status-json"]
    if spec.feedback_timeout is not None:
        cargv += ["--feedback-timeout", str(spec.feedback_timeout)]
    ready = threading.Event()
    ready_line: list[str] = []
    vehicle_err: list[str] = []
    result_line: list[dict] = []
    timings = {}

    def on_vehicle_out(line: str) -> None:
        if line.startswith("READY") and not ready.is_set():
            ready_line.append(line)
            ready.set()

    def on_vehicle_err(line: str) -> None:
        vehicle_err.append(line)
        if len(vehicle_err) > 50:
            del vehicle_err[0]

    def on_companion_out(line: str) -> None:
        if line.startswith("STATUS "):
            status.show(json.loads(line[7:]))
        elif line.startswith("RESULT "):
            result_line.append(json.loads(line[7:]))

    def on_companion_err(line: str) -> None:
        status.event(line)

    outcome, code = "running", None
    vehicle = companion = None
    deadline = time.monotonic() + spec.timeout
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if threading.current_thread() is threading.main_thread() else None
    try:
        vehicle = _Proc("vehicle", vargv, run_dir / files["vehicle_log"], on_vehicle_out, on_vehicle_err)
        status.event(f"launch: vehicle pid {vehicle.pid} ({spec.profile}, {'real time' if spec.realtime else 'lockstep'})")
        t_ready_deadline = time.monotonic() + min(READY_TIMEOUT, spec.timeout)
        while not ready.wait(0.05):
            if vehicle.poll() is not None or time.monotonic() > t_ready_deadline:
                break
        if not ready.is_set():
            rc = vehicle.stop()
            vehicle.close()
            last = next((l for l in reversed(vehicle_err) if l.strip()), "")
            why = last or f"no READY line within {READY_TIMEOUT:g} s"
            outcome, code = f"vehicle did not start: {why}", 2 if rc == 2 else EXIT_VEHICLE_DIED
        else:
            timings["vehicle_ready"] = time.time()
            status.event(f"launch: {ready_line[0]}")
            companion = _Proc("companion", cargv, run_dir / files["companion_log"], on_companion_out, on_companion_err)
            status.event(f"launch: companion pid {companion.pid}")
            while True:
                crc, vrc = companion.poll(), vehicle.poll()
                if crc is not None:
                    break
                if vrc is not None:
                    outcome, code = f"vehicle process ended during the flight (exit {vrc})", EXIT_VEHICLE_DIED
                    break
                if time.monotonic() > deadline:
                    outcome, code = f"timeout after {spec.timeout:g} s", EXIT_TIMEOUT
                    break
                time.sleep(0.02)
    except KeyboardInterrupt:
        outcome, code = "interrupted", 130
    finally:
        # Teardown must finish: a second Ctrl-C or a SIGTERM now would leave a child running.
        main_thread = threading.current_thread() is threading.main_thread()
        held = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)} \
            if main_thread else {}
        try:
            crc = vrc = None
            if companion is not None:
                crc = companion.stop()
                companion.close()
            if vehicle is not None:
                vrc = vehicle.stop()
                vehicle.close()
            status.end()
        finally:
            for sig, handler in held.items():
                signal.signal(sig, handler)
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    timings["end"] = time.time()
    comp = _read_json(run_dir / "companion.json") or (result_line[0] if result_line else None)
    if code is None:
        # The companion ended the flight on its own.
        if comp is not None and crc == comp.get("exit_code"):
            code = crc
            outcome = comp.get("reason", EXIT_CODES.get(crc, ""))
        elif crc is not None and crc < 0:
            outcome, code = f"companion process killed by signal {-crc}", EXIT_COMPANION_DIED
        else:
            outcome, code = f"companion process ended with exit {crc} without a result", EXIT_COMPANION_DIED
    rows = read_flight_csv(run_dir / files["csv"])
    T = spec.params.T
    metrics = flight_metrics(rows, T) if comp is None else {k: comp[k] for k in ("iae", "peak_error", "duration",
                                                                                  "samples") if k in comp}
    paper = _paper_iae(spec)
    truth = truth_metrics(rows, read_truth_csv(run_dir / files["truth"]), T)
    epoch = (comp or {}).get("epoch", {})
    start_t, end_t = epoch.get("mission_start"), epoch.get("mission_end")
    summary = {
        "mission": spec.mission.name, "completed": code == 0, "exit_code": code, "outcome": outcome,
        "iae": (truth or metrics).get("iae"), "paper_iae": paper,
        "peak_error": (truth or metrics).get("peak_error"),
        "iae_source": ("the vehicle's ground truth (truth.csv), as the in-process runner" if truth else
                       "the vehicle's estimate (ODOMETRY, with the configured measurement noise)"),
        "iae_estimate": metrics.get("iae"),
        "time_in_offboard": comp.get("time_in_offboard") if comp else (len(rows) * T if rows else 0.0),
        "controller": spec.controller, "profile": spec.profile, "lockstep": not spec.realtime,
        "experiment": spec.mission.experiment,
        "samples": metrics.get("samples", len(rows)),
        "timing": {
            "startup_s": (start_t - t_launch) if start_t else None,
            "vehicle_ready_s": (timings["vehicle_ready"] - t_launch) if "vehicle_ready" in timings else None,
            "flight_wall_s": (end_t - start_t) if start_t and end_t else None,
            "total_wall_s": timings["end"] - t_launch,
        },
        "processes": {"vehicle": {"pid": vehicle.pid if vehicle else None, "exit": vrc, "argv": vargv},
                      "companion": {"pid": companion.pid if companion else None, "exit": crc, "argv": cargv}},
        "companion": {k: comp[k] for k in ("latency_us", "states_received", "setpoints_sent", "saturated_steps",
                                           "thrust_clamped", "rejected_inbound", "modes", "vehicle")
                      if comp and k in comp},
        "files": {k: v for k, v in files.items() if (run_dir / v).exists() or k == "summary"},
        "run_dir": str(run_dir),
    }
    if spec.plots and rows:
        summary["plots"] = _plots(rows, run_dir, spec, err)
    write_json(run_dir / files["summary"], summary)
    return summary


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_truth_csv(path) -> dict:
    """time_usec -> true (x, y, z, psi) from the vehicle's ``--truth-csv``; {} when absent or unreadable."""
    try:
        lines = pathlib.Path(path).read_text().split("\n")
    except OSError:
        return {}
    out = {}
    for line in lines[1:]:
        vals = line.split(",")
        if len(vals) != 7:
            continue          # header mismatch or a last line cut short
        try:
            t, x, y, z, _, _, psi = (float(v) for v in vals)
        except ValueError:
            continue
        out[int(t)] = (x, y, z, psi)
    return out


def truth_metrics(rows, truth: dict, T: float) -> dict | None:
    """IAE and peak error of the flight on the vehicle's true pose, matched by time stamp; None without truth."""
    import numpy as np
    if not rows or not truth:
        return None
    t_col = ROW_NAMES.index("time_usec")
    ref_cols = [ROW_NAMES.index(f"ref_{a}") for a in AXES]
    matched = [(r, truth[int(r[t_col])]) for r in rows if int(r[t_col]) in truth]
    if len(matched) < len(rows):
        return None           # the record does not cover the flight: do not mix sources
    ref = np.asarray([[r[c] for c in ref_cols] for r, _ in matched])
    return error_metrics(ref, np.asarray([tr for _, tr in matched]), T)


def read_flight_csv(path) -> list[tuple]:
    """Rows of a flight CSV; a last line cut short (a killed process) is dropped."""
    try:
        text = pathlib.Path(path).read_text()
    except OSError:
        return []
    lines = text.split("\n")
    if not lines or lines[0].split(",") != list(ROW_NAMES):
        return []
    out = []
    n = len(ROW_NAMES)
    for line in lines[1:]:
        vals = line.split(",")
        if len(vals) != n:
            continue
        try:
            out.append(tuple(float(v) for v in vals))
        except ValueError:
            continue
    return out


def _paper_iae(spec: LaunchSpec):
    from companion.paper import PAPER_IAE
    exp = spec.experiment
    if exp is None or exp.paper_table is None:
        return None
    return PAPER_IAE.get(exp.paper_table, {}).get(LABELS[spec.controller])


def _plots(rows, run_dir: pathlib.Path, spec: LaunchSpec, err) -> list[str]:
    from companion.plots import PlotsUnavailable, pyplot, save_figure
    import numpy as np
    try:
        plt = pyplot()
    except PlotsUnavailable as exc:
        print(f"launch: {exc}", file=err)
        return []
    a = np.asarray(rows)
    t = a[:, 0]
    out = []
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, ("x (m)", "y (m)", "z (m)", "psi (rad)"))):
        ax.plot(t, a[:, 3 + i], "k--", lw=1.2, label="reference")
        ax.plot(t, a[:, 7 + i if i < 3 else 12], lw=1.0, label=LABELS[spec.controller])
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("mission time (s)")
    out.append(save_figure(fig, run_dir / "position.png",
                           f"{spec.mission.name}: reference and state (paper frame, z up), over MAVLink").name)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, a[:, 16], lw=1.0)
    axes[0].set_ylabel("U1 (m/s^2)")
    axes[1].plot(t, a[:, 17], lw=1.0, label="phi_d")
    axes[1].plot(t, a[:, 10], lw=0.8, label="phi")
    axes[1].plot(t, a[:, 18], lw=1.0, label="theta_d")
    axes[1].plot(t, a[:, 11], lw=0.8, label="theta")
    axes[1].set_ylabel("rad")
    axes[1].legend(fontsize=8, ncol=4)
    axes[2].plot(t, a[:, 20], lw=1.0)
    axes[2].set_ylabel("thrust (normalized)")
    axes[2].set_xlabel("mission time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    out.append(save_figure(fig, run_dir / "commands.png",
                           f"{spec.mission.name}: commands sent (SET_ATTITUDE_TARGET)").name)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot()
    ax.plot(a[:, 4], a[:, 3], "k--", lw=1.2, label="reference")
    ax.plot(a[:, 8], a[:, 7], lw=1.0, label="flown")
    ax.set_xlabel("y (m, West)")
    ax.set_ylabel("x (m, North)")
    ax.invert_xaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    out.append(save_figure(fig, run_dir / "track.png", f"{spec.mission.name}: track seen from above").name)
    return out


def format_table(summary: dict) -> str:
    """The results table: IAE per axis (and the paper's, where there is one), peak error, time in offboard."""
    iae = summary.get("iae") or {}
    peak = summary.get("peak_error") or {}
    paper = summary.get("paper_iae")
    head = f"{'axis':5s} {'IAE':>9s}"
    if paper:
        head += f" {'paper':>9s} {'rel.err':>8s}"
    head += f" {'peak |e|':>9s}"
    lines = [f"mission {summary['mission']} ({summary['controller']}, {summary['profile']}, "
             f"{'lockstep' if summary['lockstep'] else 'real time'}): "
             f"{'completed' if summary['completed'] else 'NOT completed'} - {summary['outcome']}", head]
    def num(d, a):   # a missing or null figure (no flight) shows as nan
        v = d.get(a)
        return math.nan if v is None else v

    for a in AXES:
        v = num(iae, a)
        row = f"{a:5s} {v:9.4f}"
        if paper:
            pv = num(paper, a)
            rel = (v - pv) / pv if pv else math.nan
            row += f" {pv:9.4f} {rel:+8.1%}"
        row += f" {num(peak, a):9.4f}"
        lines.append(row)
    t = summary.get("timing", {})
    lines.append(f"time in offboard {summary.get('time_in_offboard', 0.0):.2f} s; "
                 f"start-up {_s(t.get('startup_s'))}, flight {_s(t.get('flight_wall_s'))} wall")
    lines.append(f"run folder: {summary['run_dir']}")
    return "\n".join(lines)


def _s(v) -> str:
    return "-" if v is None else f"{v:.2f} s"


def prepare(args) -> LaunchSpec:
    return LaunchSpec(args)


def run(args) -> int:
    spec = prepare(args)                      # every input validated before anything is started or written
    from companion.runfolder import make_run_dir
    run_dir = make_run_dir(spec.out, spec.mission.name)
    summary = launch(spec, run_dir)
    if spec.json:
        print(dumps(summary, indent=2))
    else:
        print(format_table(summary))
    return int(summary["exit_code"])
