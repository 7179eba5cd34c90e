"""pytest plugin (registered as the ``pytest11`` entry point ``adrc_sitl``: active wherever the package is
installed): the ``sitl`` fixture, for a user's own mission and client tests.

``sitl.fly(MISSION, ...)`` flies a mission as ``adrc-sitl launch`` does (the vehicle and the companion as OS
processes over MAVLink, in lockstep by default) into a run folder under the test's ``tmp_path`` and returns a
:class:`Flight`: its summary (``summary.json``), ``passed``, and ``failure``, the criteria it missed in words, so
that ``assert flight.passed, flight.failure`` names them in pytest's report.  ``sitl.start(...)`` does the same
without waiting (``.gcs_url`` is there once the vehicle is up: watch or command it meanwhile; ``.wait()``).

``sitl.vehicle(...)`` starts the vehicle alone, for a client of the user's own (pymavlink, MAVSDK, a ground
station): :class:`SitlVehicle` gives the offboard link's URLs (``offboard_url`` for pymavlink, ``mavsdk_url``
for MAVSDK; the vehicle sends there, as PX4 SITL to 14540), the ground-station link's (``gcs_url``: the vehicle
listens there), its system id, the signing key file (``signing=True``) and its PID.

Every port is free when asked for (bound to port 0 and read), every process is ended at teardown by its PID
(SIGTERM, then SIGKILL), the children of a launch included.  The plugin imports nothing heavy until a test
asks for ``sitl``.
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

import pytest

__all__ = ["sitl", "Sitl", "Flight", "RunningFlight", "SitlVehicle"]

_READY_PREFIX = "launch: "     # launch relays the vehicle's READY line (sim_bridge.harness.READY_RE) after it


def _end_pid(pid: int, grace: float = 5.0) -> None:
    """SIGTERM, then SIGKILL after ``grace`` s, of a process that is not our child (a launch's vehicle)."""
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.02)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


class Flight:
    """A finished flight: ``summary`` (the launch's summary.json), ``exit_code``, ``run_dir``, ``stderr``."""

    def __init__(self, exit_code: int, summary: dict | None, run_dir: pathlib.Path, stderr: str):
        from sim_bridge.missiontest import case_failures
        self.exit_code = exit_code
        self.summary = summary or {}
        self.run_dir = run_dir
        self.stderr = stderr
        self.failures = case_failures(self.summary)

    @property
    def passed(self) -> bool:
        """The mission completed and every acceptance criterion held."""
        from sim_bridge.missiontest import case_passed
        return case_passed(self.exit_code, self.summary, self.failures)

    @property
    def failure(self) -> str:
        """The criteria missed, or why the flight did not complete ("" when it passed)."""
        if self.passed:
            return ""
        if self.failures:
            return "; ".join(self.failures)
        return self.summary.get("outcome") or f"launch exit {self.exit_code}: {self.stderr.strip()[-500:]}"

    def __repr__(self) -> str:
        return f"Flight({self.summary.get('mission')!r}, passed={self.passed}, failure={self.failure!r})"


class RunningFlight:
    """A launch in flight: ``gcs_url`` once the vehicle is up, ``vehicle_pid``, ``companion_pid``; :meth:`wait`."""

    def __init__(self, argv: list[str], run_root: pathlib.Path):
        self.run_root = run_root
        self.proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "launch", "--json", *argv],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                     text=True)
        self.pid = self.proc.pid
        self.vehicle_pid: int | None = None
        self.companion_pid: int | None = None
        self.gcs_url: str | None = None
        self.system_id: int | None = None
        self._ready = threading.Event()
        self._err: list[str] = []
        self._reader = threading.Thread(target=self._read_err, daemon=True)
        self._reader.start()
        self._flight: Flight | None = None

    def _read_err(self) -> None:
        from sim_bridge.harness import READY_RE
        from sim_bridge.launch.processes import PID_EVENT
        for line in self.proc.stderr:
            self._err.append(line)
            m = PID_EVENT.search(line)
            if m:
                setattr(self, f"{m.group(1)}_pid", int(m.group(2)))
            m = READY_RE.match(line.strip()[len(_READY_PREFIX):]) if line.startswith(_READY_PREFIX) else None
            if m:
                self.system_id = int(m.group(1))
                self.gcs_url = f"udpout:{m.group(4)}:{m.group(5)}"
                self._ready.set()
        self._ready.set()

    def wait_ready(self, timeout: float = 30.0) -> str:
        """The ground-station URL (pymavlink's: the vehicle listens there) once the vehicle is up."""
        if not self._ready.wait(timeout) or self.gcs_url is None:
            raise RuntimeError(f"the vehicle did not come up: {''.join(self._err)[-2000:]}")
        return self.gcs_url

    def wait(self, timeout: float = 300.0) -> Flight:
        """The finished flight (the launch ended on its own, or was ended after ``timeout`` s)."""
        if self._flight is not None:
            return self._flight
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.close()
            out = ""
        self._reader.join(5)
        try:
            summary = json.loads(out) if out else None
        except ValueError:
            summary = None
        run_dir = pathlib.Path(summary["run_dir"]) if summary and summary.get("run_dir") else self.run_root
        self._flight = Flight(self.proc.returncode if self.proc.returncode is not None else -1, summary, run_dir,
                              "".join(self._err))
        return self._flight

    def close(self) -> None:
        """End the launch and both its children, by PID."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for pid in (self.vehicle_pid, self.companion_pid):
            if pid is not None:
                _end_pid(pid)


class SitlVehicle:
    """The vehicle alone (``adrc-sitl vehicle``), for the user's own client."""

    def __init__(self, args: list[str], offboard_port: int, signing_key: pathlib.Path | None, tlog: pathlib.Path):
        from sim_bridge.harness import VehicleProcess
        self.process = VehicleProcess(args)
        ready = self.process.ready
        self.pid = self.process.pid
        self.system_id = ready["sysid"]
        self.offboard_port = offboard_port
        self.offboard_url = f"udpin:127.0.0.1:{offboard_port}"       # pymavlink: where the vehicle sends
        self.mavsdk_url = f"udpin://127.0.0.1:{offboard_port}"       # MAVSDK's form of the same
        self.gcs_port = ready["gcs"][1]
        self.gcs_url = f"udpout:127.0.0.1:{self.gcs_port}"           # the vehicle listens there
        self.signing_key = signing_key
        self.tlog = tlog

    def close(self) -> None:
        self.process.stop()


class Sitl:
    """What the ``sitl`` fixture hands a test (one per test; everything it started ends with the test)."""

    def __init__(self, root: pathlib.Path):
        self.root = root
        self._started: list = []
        self._n = 0

    def _folder(self, label: str) -> pathlib.Path:
        self._n += 1
        d = self.root / f"sitl-{self._n:02d}-{label}"
        d.mkdir(parents=True)
        return d

    def start(self, mission, controller: str | None = None, profile: str | None = None, params=None,
              vehicle_params: dict | None = None, realtime: bool = False, seed: int | None = None,
              signing: bool = True, timeout: float | None = None) -> RunningFlight:
        """Start ``adrc-sitl launch`` of ``mission`` (a shipped name or a file) without waiting."""
        root = self._folder(pathlib.Path(str(mission)).stem)
        argv = ["--mission", str(mission), "--gcs-url", "none", "--no-plots", "--out", str(root),
                "--after-takeover", "stop"]
        if controller:
            argv += ["--controller", controller]
        if profile:
            argv += ["--profile", profile]
        if params is not None:
            argv += ["--params", str(params)]
        for k, v in (vehicle_params or {}).items():
            argv += ["--vehicle-param", f"{k}={v}"]
        if realtime:
            argv.append("--realtime")
        if seed is not None:
            argv += ["--seed", str(seed)]
        if not signing:
            argv.append("--no-signing")
        if timeout is not None:
            argv += ["--timeout", str(timeout)]
        flight = RunningFlight(argv, root)
        self._started.append(flight)
        return flight

    def fly(self, mission, **kw) -> Flight:
        """Fly ``mission`` (see :meth:`start` for the options) and return the finished :class:`Flight`."""
        return self.start(mission, **kw).wait()

    def vehicle(self, profile: str = "realistic", lockstep: bool = False, params: dict | None = None,
                signing: bool = False) -> SitlVehicle:
        """Start the vehicle alone, in real time by default (a client's own clock), unsigned unless ``signing``."""
        from mavlink_defs.connection import free_udp_port
        d = self._folder(f"vehicle-{profile}")
        port = free_udp_port()
        args = ["--profile", profile, "--lockstep" if lockstep else "--realtime",
                "--offboard-url", f"udpout:127.0.0.1:{port}", "--gcs-url", "udpin:127.0.0.1:0",
                "--tlog", str(d / "vehicle.tlog")]
        if params:
            import yaml
            cfg = d / "vehicle.yaml"
            cfg.write_text(yaml.safe_dump({"params": dict(params)}))
            args += ["--config", str(cfg)]
        key = None
        if signing:
            from companion.keygen import write_key
            key = d / "signing.key"
            write_key(key)
            args += ["--signing-key", str(key)]
        v = SitlVehicle(args, port, key, d / "vehicle.tlog")
        self._started.append(v)
        return v

    def close(self) -> None:
        for thing in reversed(self._started):
            thing.close()
        self._started.clear()


@pytest.fixture
def sitl(tmp_path):
    """Start vehicles and missions for this test (``sitl.fly``, ``sitl.start``, ``sitl.vehicle``); all of them end
    with it, by PID."""
    s = Sitl(tmp_path)
    try:
        yield s
    finally:
        s.close()
