"""The two processes of a launch: start them, pump their output, watch them, end them by PID.

The vehicle (``python -m sim_bridge.cli``) and the companion (``python -m
companion.offboard``) each read the run plan (``--plan``); the vehicle sends
the offboard link to a free UDP port on 127.0.0.1 where the companion
listens.  Teardown always completes: signals are held until both children
have ended (SIGTERM, then SIGKILL after a grace period).
"""
from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from companion.cli import PARENT_ENV
from companion.keygen import write_key
from mavlink_defs.connection import free_udp_port

__all__ = ["ChildProcess", "LiveStatus", "RunFiles", "Outcome", "fly", "READY_TIMEOUT",
           "EXIT_VEHICLE_DIED", "EXIT_COMPANION_DIED", "EXIT_TIMEOUT"]

READY_TIMEOUT = 30.0
EXIT_VEHICLE_DIED, EXIT_COMPANION_DIED, EXIT_TIMEOUT = 6, 7, 124


@dataclass(frozen=True)
class RunFiles:
    """The files of a run folder, by role."""

    plan: str = "plan.yaml"
    mission: str = "mission.yaml"
    vehicle_tlog: str = "vehicle.tlog"
    companion_tlog: str = "companion.tlog"
    csv: str = "flight.csv"
    truth: str = "truth.csv"
    vehicle_log: str = "vehicle.log"
    companion_log: str = "companion.log"
    companion_result: str = "companion.json"
    summary: str = "summary.json"
    signing_key: str = "signing.key"

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class ChildProcess:
    """A child process whose stdout/stderr are pumped by threads into a log (and callbacks)."""

    def __init__(self, name: str, argv: list[str], log_path: pathlib.Path, on_stdout=None, on_stderr=None):
        self.name = name
        self.argv = argv
        self.log = open(log_path, "w", buffering=1)
        self.lock = threading.Lock()
        # The child ends with launch even if launch is killed (companion.cli.die_with_parent).
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())})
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


class LiveStatus:
    """The one-line live status, from the companion's STATUS lines."""

    def __init__(self, stream):
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.last = 0.0
        self.width = 0
        self.lock = threading.Lock()

    def show(self, st: dict) -> None:
        now = time.monotonic()
        if not self.tty and (now - self.last < 2.0 or st.get("phase") != "mission"):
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


@dataclass
class Outcome:
    """How the run ended (``code`` None: the companion ended it; its result decides), and what is known of it."""

    text: str = "running"
    code: int | None = None
    vehicle_exit: int | None = None
    companion_exit: int | None = None
    vehicle_argv: list = field(default_factory=list)
    companion_argv: list = field(default_factory=list)
    vehicle_pid: int | None = None
    companion_pid: int | None = None
    vehicle_ready: float | None = None
    result_line: dict | None = None


def _module(name: str) -> list[str]:
    """Run one subcommand's module directly (the same arguments and exit codes as ``adrc-sitl <command>``)."""
    return [sys.executable, "-m", name]


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def fly(plan, run_dir: pathlib.Path, files: RunFiles, status: LiveStatus) -> Outcome:
    """Start the vehicle, wait for READY, start the companion, wait for one of them to end; end both."""
    port = free_udp_port()
    plan_path = str(run_dir / files.plan)
    out = Outcome()
    out.vehicle_argv = _module("sim_bridge.cli") + [
        "--plan", plan_path, "--instance", str(plan.instance), "--realtime" if plan.realtime else "--lockstep",
        "--offboard-url", f"udpout:127.0.0.1:{port}", "--gcs-url", plan.gcs_url,
        "--tlog", str(run_dir / files.vehicle_tlog), "--truth-csv", str(run_dir / files.truth)]
    out.companion_argv = _module("companion.offboard") + [
        "--plan", plan_path, "--connect", f"udpin:127.0.0.1:{port}",
        "--tlog", str(run_dir / files.companion_tlog), "--csv", str(run_dir / files.csv),
        "--result", str(run_dir / files.companion_result), "--status-json"]
    if plan.feedback_timeout is not None:
        out.companion_argv += ["--feedback-timeout", str(plan.feedback_timeout)]
    if plan.signing:
        key = plan.signing_key
        if key is None:
            key = run_dir / files.signing_key
            write_key(key)                    # mode 0600, for this run only
        out.vehicle_argv += ["--signing-key", str(key)]
        out.companion_argv += ["--signing-key", str(key)]
    ready = threading.Event()
    ready_line: list[str] = []
    vehicle_err: list[str] = []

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
            out.result_line = json.loads(line[7:])

    vehicle = companion = None
    deadline = time.monotonic() + plan.timeout
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        vehicle = ChildProcess("vehicle", out.vehicle_argv, run_dir / files.vehicle_log, on_vehicle_out,
                               on_vehicle_err)
        out.vehicle_pid = vehicle.pid
        status.event(f"launch: vehicle pid {vehicle.pid} ({plan.profile}, "
                     f"{'real time' if plan.realtime else 'lockstep'})")
        ready_deadline = time.monotonic() + min(READY_TIMEOUT, plan.timeout)
        while not ready.wait(0.05):
            if vehicle.poll() is not None or time.monotonic() > ready_deadline:
                break
        if not ready.is_set():
            rc = vehicle.stop()
            last = next((ln for ln in reversed(vehicle_err) if ln.strip()), "")
            out.text = f"vehicle did not start: {last or f'no READY line within {READY_TIMEOUT:g} s'}"
            out.code = 2 if rc == 2 else EXIT_VEHICLE_DIED
        else:
            out.vehicle_ready = time.time()
            status.event(f"launch: {ready_line[0]}")
            companion = ChildProcess("companion", out.companion_argv, run_dir / files.companion_log,
                                     on_companion_out, status.event)
            out.companion_pid = companion.pid
            status.event(f"launch: companion pid {companion.pid}")
            while companion.poll() is None:
                vrc = vehicle.poll()
                if vrc is not None:
                    out.text, out.code = f"vehicle process ended during the flight (exit {vrc})", EXIT_VEHICLE_DIED
                    break
                if time.monotonic() > deadline:
                    out.text, out.code = f"timeout after {plan.timeout:g} s", EXIT_TIMEOUT
                    break
                time.sleep(0.02)
    except KeyboardInterrupt:
        out.text, out.code = "interrupted", 130
    finally:
        # Teardown must finish: a second Ctrl-C or a SIGTERM now would leave a child running.
        held = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)} \
            if main_thread else {}
        try:
            if companion is not None:
                out.companion_exit = companion.stop()
                companion.close()
            if vehicle is not None:
                out.vehicle_exit = vehicle.stop()
                vehicle.close()
            status.end()
        finally:
            for sig, handler in held.items():
                signal.signal(sig, handler)
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    return out
