"""The two processes of a launch: start them, pump their output, watch them, end them by PID.

The vehicle (``python -m sim_bridge.cli``) and the companion (``python -m
companion.offboard``), forked from launch with those command lines' arguments
(:class:`ForkedChild`; ``ADRC_SITL_SPAWN=exec``: run as they are), each read
the run plan (``--plan``); the vehicle sends
the offboard link to a free UDP port on 127.0.0.1 where the companion
listens.  Teardown always completes: signals are held until both children
have ended (SIGTERM, then SIGKILL after a grace period).

Beside a ground station.  The vehicle's ground-station link goes to the
plan's ``gcs_url``; sent to the shared port 14550 on this host it leaves from
PX4 SITL's local port 18570+N (:func:`gcs_vehicle_args`), so a second vehicle
of the same instance (system id N+1) cannot start beside the first one, and
launch says why (:func:`start_failure_text`).  ``none`` makes the link listen
on a free loopback port and send nothing until a ground station connects.
When a ground station (or a failsafe) takes the vehicle over, the companion
stops (exit 4); with ``after_takeover: wait`` the vehicle then stays up, in
the ground station's hands, until launch is interrupted (Ctrl-C, SIGTERM) or
an explicit ``--timeout`` (:func:`takeover_mode`, :func:`takeover_text`).
"""
from __future__ import annotations

import gc
import importlib
import ipaddress
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field

from companion.cli import PARENT_ENV, UsageError
from companion.keygen import write_key
from companion.offboard.phases import EXIT_TAKEN_OVER
from mavlink_defs.connection import free_udp_port, parse_url
from mavlink_defs.px4 import GCS_LOCAL, GCS_REMOTE
from sim_bridge.launch.plan import GCS_NONE

__all__ = ["ChildProcess", "ForkedChild", "spawn_mode", "preload", "SPAWN_ENV", "LiveStatus", "RunFiles", "Outcome",
           "fly", "READY_TIMEOUT", "PID_EVENT", "EXIT_VEHICLE_DIED", "EXIT_COMPANION_DIED", "EXIT_TIMEOUT",
           "gcs_vehicle_args", "gcs_text", "start_failure_text", "takeover_mode", "takeover_text"]

READY_TIMEOUT = 30.0
EXIT_VEHICLE_DIED, EXIT_COMPANION_DIED, EXIT_TIMEOUT = 6, 7, 124
PROCESS_NAME_PREFIX = "adrc-"      # a forked child's name for ps / pgrep: adrc-vehicle, adrc-companion
SPAWN_ENV = "ADRC_SITL_SPAWN"      # how children start: fork (ForkedChild) or exec (spawn_mode)
# The status line launch writes as it starts each child (read by adrc-sitl test and the pytest plugin).
PID_EVENT = re.compile(r"launch: (vehicle|companion) pid (\d+)")
GCS_LISTEN = "udpin:127.0.0.1:0"     # --gcs-url none: a free loopback port; nothing sent until a peer writes


@dataclass(frozen=True)
class RunFiles:
    """The files of a run folder, by role."""

    plan: str = "plan.yaml"
    mission: str = "mission.yaml"
    vehicle_tlog: str = "vehicle.tlog"      # the offboard link (simulated time in lockstep)
    gcs_tlog: str = "gcs.tlog"              # the GCS link (its high-rate streams on the wall clock in lockstep)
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


_FORK_LOCK = threading.Lock()
# Python 3.12 warns of fork() beside other threads: the child runs none of them and touches none of their locks
# (its streams are new, see ForkedChild._child), and what it imports launch has imported first (preload).
warnings.filterwarnings("ignore", message=r".*use of fork\(\) may lead to deadlocks in the child",
                        category=DeprecationWarning)


class ForkedChild:
    """A child forked from this process that runs a command's ``main(argv)`` with the interface of
    :class:`subprocess.Popen` that :class:`ChildProcess` uses (``pid``, ``poll``, ``wait``, ``send_signal``,
    ``kill``, ``returncode``, text ``stdout`` / ``stderr``).

    It is what ``Popen([sys.executable, "-m", module, *argv], start_new_session=True, stdin=DEVNULL)`` would
    run, without starting an interpreter and importing every module again (most of a child's start-up): the
    child gets a session of its own, /dev/null on stdin, pipes on stdout and stderr, every other descriptor
    closed (as ``close_fds``), a fresh interpreter's signal dispositions (Ctrl-C raises KeyboardInterrupt) and
    an empty mask, and ``env`` added to its environment; it ends by ``os._exit`` with main's exit code (killed
    by SIGINT after an uncaught Ctrl-C, as an interpreter), so nothing of this process's stack, threads or exit
    handlers runs in it.  POSIX only (:func:`spawn_mode` chooses it only where ``os.fork`` exists)."""

    def __init__(self, main, argv: list[str], env: dict, name: str = ""):
        out_r, out_w = os.pipe()
        err_r, err_w = os.pipe()
        # One fork at a time (adrc-sitl test starts cases from several threads): the collector's frozen set is
        # the process's, not the thread's.  The signals launch handles are blocked across the fork, so none can
        # reach the child before it has its own dispositions (it would run launch's handlers, and its teardown).
        with _FORK_LOCK:
            held = signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
            gc.freeze()         # this process's objects: the child's collector never scans (or copies) them
            try:
                pid = os.fork()
                if pid == 0:                            # pragma: no cover (the child; its exit code is tested)
                    self._child(main, argv, env, out_w, err_w, name)
            except BaseException:
                for fd in (out_r, out_w, err_r, err_w):
                    os.close(fd)
                raise
            finally:
                gc.unfreeze()
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
        os.close(out_w)
        os.close(err_w)
        self.pid = pid
        self.returncode: int | None = None
        self.stdout = open(out_r, "r", buffering=1, encoding="utf-8", errors="replace")
        self.stderr = open(err_r, "r", buffering=1, encoding="utf-8", errors="replace")

    @staticmethod
    def _child(main, argv, env, out_w, err_w, name):
        code, interrupted = 1, False
        try:
            os.setsid()
            _set_comm(name)
            devnull = os.open(os.devnull, os.O_RDONLY)
            os.dup2(devnull, 0)
            os.dup2(out_w, 1)
            os.dup2(err_w, 2)
            os.closerange(3, _max_fd())
            # A fresh interpreter's dispositions: Ctrl-C raises KeyboardInterrupt, the others end the process.
            signal.signal(signal.SIGINT, signal.default_int_handler)
            for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP):
                signal.signal(sig, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, ())
            sys.stdin = open(0, "r", closefd=False)
            sys.stdout = open(1, "w", buffering=1, encoding="utf-8", closefd=False)
            sys.stderr = open(2, "w", buffering=1, encoding="utf-8", errors="backslashreplace", closefd=False)
            os.environ.update(env)
            rc = main(argv)
            code = 0 if rc is None else rc          # as sys.exit(main()) would end
        except SystemExit as exc:
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException as exc:
            import traceback
            traceback.print_exc()
            interrupted = isinstance(exc, KeyboardInterrupt)
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
                if interrupted:         # as an interpreter ends on an uncaught Ctrl-C: killed by SIGINT itself
                    signal.signal(signal.SIGINT, signal.SIG_DFL)
                    os.kill(os.getpid(), signal.SIGINT)
            finally:
                os._exit(code if isinstance(code, int) else 1)

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:       # reaped elsewhere: as Popen, taken as ended
                self.returncode = 0
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _set_comm(name: str) -> None:
    """The name ps, top and pgrep show for the process (Linux ``prctl(PR_SET_NAME)``, 15 bytes), e.g.
    ``adrc-companion``; its command line stays launch's."""
    if name and sys.platform.startswith("linux"):
        import ctypes
        try:
            ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)      # PR_SET_NAME = 15
        except (OSError, AttributeError):
            pass


def _max_fd() -> int:
    try:
        return os.sysconf("SC_OPEN_MAX")
    except (AttributeError, ValueError, OSError):
        return 4096


SPAWN_MODES = ("fork", "exec")


def spawn_mode() -> str:
    """How launch starts its children: ``fork`` (:class:`ForkedChild`; Linux's default) or ``exec`` (a fresh
    interpreter each, on the command lines of the summary; the default elsewhere: on macOS a fork without exec
    is unsafe once some system libraries are loaded, which is why Python's multiprocessing spawns there), from
    ``ADRC_SITL_SPAWN``; another value is a UsageError."""
    how = os.environ.get(SPAWN_ENV, "").strip().lower() or ("fork" if sys.platform.startswith("linux") else "exec")
    if how not in SPAWN_MODES:
        raise UsageError(f"{SPAWN_ENV}={os.environ[SPAWN_ENV]!r}: allowed {', '.join(SPAWN_MODES)}")
    return "fork" if how == "fork" and hasattr(os, "fork") else "exec"


class ChildProcess:
    """A child process whose stdout/stderr are pumped by threads into a log (and callbacks).  With ``main``
    (the command's entry, called with ``argv``'s arguments after ``-m module``) it is forked from this process
    (:class:`ForkedChild`), else ``argv`` is run."""

    def __init__(self, name: str, argv: list[str], log_path: pathlib.Path, on_stdout=None, on_stderr=None,
                 main=None):
        self.name = name
        self.argv = argv
        self.log = open(log_path, "w", buffering=1)
        self.lock = threading.Lock()
        # The child ends with launch even if launch is killed (companion.cli.die_with_parent).
        extra = {"PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())}
        self.started = "fork" if main is not None and spawn_mode() == "fork" else "exec"
        if self.started == "fork":
            # argv is [python, -m, module, *arguments] (_module): main gets the arguments.
            self.p = ForkedChild(main, argv[3:], extra, name=f"{PROCESS_NAME_PREFIX}{name}")
        else:
            self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      stdin=subprocess.DEVNULL, env=dict(os.environ, **extra),
                                      start_new_session=True, text=True, bufsize=1)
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
        stream.close()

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
    started: str | None = None         # how the children were started: fork | exec (spawn_mode)
    result_line: dict | None = None
    kept: dict | None = None          # after a take-over, the vehicle kept running: mode, seconds, what ended it


def _loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _shared_gcs(gcs_url: str) -> bool:
    """The link goes to this host's ground-station port 14550, which every PX4 SITL vehicle shares."""
    if gcs_url == GCS_NONE:
        return False
    ep = parse_url(gcs_url, "--gcs-url")
    return ep.mode == "udpout" and ep.port == GCS_REMOTE and _loopback(ep.host)


def gcs_vehicle_args(gcs_url: str, instance: int) -> list[str]:
    """The vehicle's ground-station link flags: to 127.0.0.1:14550 from PX4 SITL's local port 18570+N (one
    vehicle per instance, as PX4); ``none``: listen on a free loopback port; else the URL as given."""
    if gcs_url == GCS_NONE:
        return ["--gcs-url", GCS_LISTEN]
    if _shared_gcs(gcs_url):
        return ["--gcs-url", gcs_url, "--gcs-bind", f"127.0.0.1:{GCS_LOCAL + instance}"]
    return ["--gcs-url", gcs_url]


def gcs_text(gcs_url: str, instance: int) -> str:
    """The start line's account of the vehicle on a ground station: its system id and where its link goes."""
    sysid = f"system id {instance + 1}"
    if gcs_url == GCS_NONE:
        return f"{sysid}, no ground-station link (it listens on 127.0.0.1, port in the READY line)"
    ep = parse_url(gcs_url, "--gcs-url")
    if ep.mode == "udpin":
        return f"{sysid}, ground-station link listening on {ep.host}:{ep.port}"
    src = f" from port {GCS_LOCAL + instance}" if _shared_gcs(gcs_url) else ""
    return f"{sysid}, ground-station link to {ep.host}:{ep.port}{src}"


def start_failure_text(line: str, gcs_url: str, instance: int) -> str:
    """Why the vehicle did not start, from its last error line; a taken instance port is named as such."""
    if _shared_gcs(gcs_url) and f"cannot bind 127.0.0.1:{GCS_LOCAL + instance}" in line:
        return (f"instance {instance} is in use: local port {GCS_LOCAL + instance} is taken (another launch or "
                f"PX4 SITL vehicle of instance {instance}, system id {instance + 1}, sends to the ground station "
                f"at 127.0.0.1:{GCS_REMOTE}); give this launch another --instance, or --gcs-url none")
    return line


def takeover_mode(companion_exit: int | None, result: dict | None) -> str | None:
    """The vehicle's mode when the companion stopped because the vehicle was taken over (its last mode seen,
    e.g. ``AUTO_LOITER``, ``OFFBOARD, disarmed``); None when the companion ended otherwise."""
    if companion_exit != EXIT_TAKEN_OVER or not result or result.get("exit_code") != EXIT_TAKEN_OVER:
        return None
    modes = result.get("modes") or []
    if not modes:
        return "unknown"
    last = str(modes[-1])
    return last.removesuffix(" armed") if last.endswith(" armed") else f"{last}, disarmed"


def takeover_text(mode: str, timeout: float | None) -> str:
    """The one line launch prints when it keeps a taken-over vehicle running."""
    until = "until you press Ctrl-C" + (f" (or --timeout {timeout:g} s after the start)" if timeout else "")
    return (f"launch: the vehicle was taken over by a ground station or a failsafe (mode {mode}); the companion "
            f"has stopped; the vehicle keeps running {until}")


class _Ended(Exception):
    """A signal ended the wait after a take-over."""


def _end_wait(signum, _frame):
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)    # held again at once: the teardown follows
    raise _Ended("Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name)


def _keep_vehicle(vehicle: ChildProcess, mode: str, deadline: float | None, timeout: float | None,
                  status: LiveStatus) -> dict:
    """Keep the taken-over vehicle running until SIGINT/SIGTERM, ``deadline`` or its own end (main thread,
    called with both signals held; they are held again when it returns)."""
    t0 = time.monotonic()
    status.end()
    status.event(takeover_text(mode, timeout))
    ended_by = None
    signal.signal(signal.SIGINT, _end_wait)
    signal.signal(signal.SIGTERM, _end_wait)
    try:
        while ended_by is None:
            rc = vehicle.poll()
            if rc is not None:
                ended_by = f"the vehicle process ended (exit {rc})"
            elif deadline is not None and time.monotonic() > deadline:
                ended_by = f"--timeout {timeout:g} s"
            else:
                time.sleep(0.05)
    except _Ended as exc:
        ended_by = str(exc)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    kept = time.monotonic() - t0
    if vehicle.poll() is None:
        status.event(f"launch: {ended_by}: ending the vehicle (pid {vehicle.pid}) after {kept:.1f} s in the "
                     "ground station's hands")
    else:
        status.event(f"launch: {ended_by} after {kept:.1f} s in the ground station's hands")
    return {"mode": mode, "seconds": kept, "ended_by": ended_by}


# What a child imports as it starts, and what launch's report imports after a flight: imported before a fork
# from a process with other threads (adrc-sitl test's cases, a launch called from a test), so that no fork
# happens while another thread is importing one of them (a child would then wait for ever on that module's
# lock, held by a thread it does not have).  adrc-sitl test imports them before its threads start.
PRELOAD = ("sim_bridge.cli", "sim_bridge.server", "sim_bridge.vehicle", "companion.offboard.cli",
           "companion.offboard.client", "companion.design_cache", "companion.keygen", "companion.runfolder",
           "companion.flightplan", "companion.airframe", "companion.mission", "ctypes", "traceback")


def preload() -> None:
    """Import :data:`PRELOAD` (see there)."""
    for module in PRELOAD:
        importlib.import_module(module)


def _main_of(module: str):
    """The command's ``main``, imported in the forked child: what only one side runs loads there, in both
    children at once, not in launch before them."""
    def main(argv):
        return importlib.import_module(module).main(argv)
    return main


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
        "--offboard-url", f"udpout:127.0.0.1:{port}", *gcs_vehicle_args(plan.gcs_url, plan.instance),
        "--tlog", str(run_dir / files.vehicle_tlog), "--gcs-tlog", str(run_dir / files.gcs_tlog),
        "--truth-csv", str(run_dir / files.truth)]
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
    if threading.active_count() > 1 and spawn_mode() == "fork":
        preload()           # other threads may be importing: what the children import is imported before
    deadline = time.monotonic() + plan.timeout
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        vehicle = ChildProcess("vehicle", out.vehicle_argv, run_dir / files.vehicle_log, on_vehicle_out,
                               on_vehicle_err, main=_main_of("sim_bridge.cli"))
        out.vehicle_pid, out.started = vehicle.pid, vehicle.started
        status.event(f"launch: vehicle pid {vehicle.pid} ({plan.profile}, "
                     f"{'real time' if plan.realtime else 'lockstep'}), {gcs_text(plan.gcs_url, plan.instance)}")
        # Both start at once (each spends most of its start importing): the companion waits for the vehicle's
        # first message on its port, whichever is ready first.
        companion = ChildProcess("companion", out.companion_argv, run_dir / files.companion_log,
                                 on_companion_out, status.event, main=_main_of("companion.offboard.cli"))
        out.companion_pid = companion.pid
        status.event(f"launch: companion pid {companion.pid}")
        ready_deadline = time.monotonic() + min(READY_TIMEOUT, plan.timeout)
        while not ready.wait(0.05):
            if vehicle.poll() is not None or time.monotonic() > ready_deadline:
                break
        if not ready.is_set():
            out.companion_exit = companion.stop()
            companion.close()
            companion = None
            rc = vehicle.stop()
            last = next((ln for ln in reversed(vehicle_err) if ln.strip()), "")
            why = start_failure_text(last, plan.gcs_url, plan.instance)
            out.text = f"vehicle did not start: {why or f'no READY line within {READY_TIMEOUT:g} s'}"
            out.code = 2 if rc == 2 else EXIT_VEHICLE_DIED
        else:
            out.vehicle_ready = time.time()
            status.event(f"launch: {ready_line[0]}")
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
                mode = takeover_mode(out.companion_exit, out.result_line) if out.code is None else None
                if mode is not None and plan.after_takeover == "wait" and main_thread and vehicle.poll() is None:
                    # The companion has ended (the pumps have read its RESULT line); the vehicle stays.
                    timeout = plan.timeout if plan.timeout_given else None
                    out.kept = _keep_vehicle(vehicle, mode, deadline if timeout else None, timeout, status)
                out.vehicle_exit = vehicle.stop()
                vehicle.close()
            status.end()
        finally:
            for sig, handler in held.items():
                signal.signal(sig, handler)
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    return out
