"""Drive a vehicle process from Python: start it with the CLI, talk to it with pymavlink.

Used by the benchmarks (:mod:`sim_bridge.bench`) and the tests: real
processes, real UDP sockets on 127.0.0.1, real pymavlink parsing.

* :func:`free_udp_port` - a port nobody is bound to (bind port 0, read it);
* :class:`VehicleProcess` - ``adrc-sitl vehicle ...`` as a child process,
  its READY line parsed, ended by PID (SIGTERM, then SIGKILL);
* :class:`Client` - a pymavlink connection (the project's dialect) with the
  few requests a ground station or an offboard script makes, each waiting
  for its answer while answering nothing else.
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs import frames
from mavlink_defs.connection import connect, free_udp_port
from mavlink_defs.px4 import FORCE_MAGIC, TYPE_MASK_ATTITUDE, custom_mode

__all__ = ["free_udp_port", "VehicleProcess", "Client", "READY_RE", "child_pids", "udp_ports", "launch_json",
           "default_sigint", "mavsdk_autopilot"]

READY_RE = re.compile(r"^READY sysid=(\d+) offboard=([\d.]+):(\d+) gcs=([\d.]+):(\d+)$")

_BASE_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _arm_params(arm: bool, force: bool) -> tuple[float, float]:
    """MAV_CMD_COMPONENT_ARM_DISARM param1, param2 (PX4's magic number forces)."""
    return (1.0 if arm else 0.0), (float(FORCE_MAGIC) if force else 0.0)


class VehicleProcess:
    """``python -m companion.cli vehicle <args>``; ``ready`` holds the parsed READY line."""

    ENTRY = ("companion.cli", "vehicle")   # ``adrc-sitl vehicle``; ("sim_bridge.cli",) runs the module alone

    def __init__(self, args, timeout: float = 20.0, env=None, entry=None):
        module, *sub = entry or self.ENTRY
        cmd = [sys.executable, "-m", module, *sub, *map(str, args)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env or dict(os.environ))
        self.ready = None
        self.line = ""
        deadline = time.monotonic() + timeout
        import selectors
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    break
                self.line = self.proc.stdout.readline()
                if not self.line:
                    break
                m = READY_RE.match(self.line.strip())
                if m:
                    self.ready = {"sysid": int(m.group(1)), "offboard": (m.group(2), int(m.group(3))),
                                  "gcs": (m.group(4), int(m.group(5)))}
                    return
        finally:
            sel.close()
        err = self.stop()
        raise RuntimeError(f"vehicle did not become ready: {self.line!r} {err[-2000:]}")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self, timeout: float = 10.0) -> str:
        """End the process by PID (SIGTERM, then SIGKILL); returns its stderr."""
        p = self.proc
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGTERM)
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout)
            except ProcessLookupError:
                pass
        try:
            err = p.stderr.read() if p.stderr else ""
        except ValueError:
            err = ""
        for f in (p.stdout, p.stderr):
            if f:
                f.close()
        return err or ""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


class Client:
    """A pymavlink client on ``udpin:127.0.0.1:PORT`` (the vehicle sends there)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, target_system: int = 1):
        self.conn = connect(f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=compid)
        self.mav = self.conn.mav
        self.target = target_system
        self.port = port
        self.skipped: list = []   # messages :meth:`wait` read past, oldest first (bounded)

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout: float = 0.2):
        return self.conn.recv_match(blocking=True, timeout=timeout)

    def drain(self, most: float = 0.5) -> None:
        """Drop what queued while nobody read (the vehicle's streams go on, so for at most ``most`` s)."""
        end = time.monotonic() + most
        while time.monotonic() < end and self.recv(0.001) is not None:   # (0 would return before reading)
            pass

    def wait(self, type_, timeout: float = 5.0, cond=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=max(0.01, deadline - time.monotonic()))
            if m is None:
                continue
            if m.get_type() == type_ and (cond is None or cond(m)):
                return m
            self.skipped.append(m)
            if len(self.skipped) > 5000:
                del self.skipped[:1000]
        return None

    def command(self, cmd: int, *params, timeout: float = 3.0, cond=None):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd and (cond is None or cond(m)))

    def set_mode(self, main: int, sub: int = 0, timeout: float = 3.0):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, _BASE_CUSTOM, main, sub, timeout=timeout)

    def arm(self, arm: bool = True, force: bool = False, timeout: float = 3.0):
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *_arm_params(arm, force), timeout=timeout)

    def set_interval(self, msgid: int, interval_us: float, timeout: float = 3.0):
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval_us, timeout=timeout)

    def setpoint(self, time_boot_ms: int, phi: float, theta: float, psi: float, thrust: float,
                 type_mask: int = TYPE_MASK_ATTITUDE, q=None, target_system=None) -> None:
        """SET_ATTITUDE_TARGET from paper-frame angles (NED quaternion on the wire)."""
        if q is None:
            q = frames.paper_euler_to_ned_quaternion(phi, theta, psi)
        ts = self.target if target_system is None else target_system
        self.mav.set_attitude_target_send(int(time_boot_ms), ts, 1, type_mask, list(q), 0.0, 0.0, 0.0, thrust)

    def param_set(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32,
                  timeout: float = 3.0):
        import struct
        wire = value
        if param_type == mavlink.MAV_PARAM_TYPE_INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self.mav.param_set_send(self.target, 1, name.encode(), wire, param_type)
        return self.wait("PARAM_VALUE", timeout, lambda m: _pname(m.param_id) == name)

    def param_get(self, name: str, timeout: float = 3.0):
        self.mav.param_request_read_send(self.target, 1, name.encode(), -1)
        return self.wait("PARAM_VALUE", timeout, lambda m: _pname(m.param_id) == name)


def _pname(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", "replace")
    return str(raw).split("\x00")[0]


@contextlib.contextmanager
def mavsdk_autopilot(port: int, timeout: float = 10.0):
    """A MAVSDK ground-station instance (the ``mavsdk`` wheel, a test extra) listening on udpin 127.0.0.1:``port``,
    yielding the first autopilot it finds; destroyed on exit."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = sdk.first_autopilot(timeout)
        if system is None:
            raise AssertionError(f"MAVSDK found no autopilot on port {port} within {timeout:g} s")
        yield system
    finally:
        sdk.destroy()


def default_sigint() -> None:
    """``preexec_fn`` for a child that must take Ctrl-C (SIGINT) as a process at a terminal does, also when the
    runner ignores SIGINT and the child would inherit that (a shell without job control starts its background
    commands so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def px4_mode(main: int, sub: int = 0) -> int:
    return custom_mode(main, sub)


class Pilot:
    """Answer every ODOMETRY of a lockstep vehicle with a set-point; keep every other message.

    ``answer(odom) -> (phi, theta, psi, thrust) | None`` in the paper frame
    (None: do not answer, e.g. to simulate a companion that stopped).
    """

    def __init__(self, client: Client):
        self.c = client
        self.msgs: list = []
        self.odom = None
        self.periods = 0
        self._answer = None      # (stamp, set-point) of the last state answered
        self.repeats = 0         # repeated states seen (answered again)

    def fly(self, answer, periods: int = 10 ** 9, until=None, wall_timeout: float = 20.0):
        """Run until ``until(msg)`` is true (returns that message), ``periods`` ODOMETRYs, or the timeout."""
        deadline = time.monotonic() + wall_timeout
        n = 0
        while n < periods and time.monotonic() < deadline:
            m = self.c.recv(0.5)
            if m is None:
                continue
            if m.get_type() == "ODOMETRY":
                if self._answer is not None and m.time_usec == self._answer[0]:
                    # The same state again (a lockstep vehicle repeats an unanswered ODOMETRY): the same answer,
                    # as the companion gives; not a new period.
                    self.repeats += 1
                    if self._answer[1] is not None:
                        self.c.setpoint(m.time_usec // 1000, *self._answer[1])
                    continue
                n += 1
                self.periods += 1
                self.odom = m
                a = answer(m)
                self._answer = (m.time_usec, a)
                if a is not None:
                    self.c.setpoint(m.time_usec // 1000, *a)
            else:
                self.msgs.append(m)
            if until is not None and until(m):
                return m
        return None

    def command(self, answer, cmd: int, *params, wall_timeout: float = 5.0):
        """Send COMMAND_LONG ``cmd`` and keep answering ODOMETRY until its COMMAND_ACK (lockstep-safe)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.c.mav.command_long_send(self.c.target, 1, cmd, 0, *p)
        return self.fly(answer, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                        wall_timeout=wall_timeout)

    def set_mode(self, answer, main: int, sub: int = 0):
        return self.command(answer, mavlink.MAV_CMD_DO_SET_MODE, _BASE_CUSTOM, main, sub)

    def arm(self, answer, arm: bool = True, force: bool = False):
        return self.command(answer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *_arm_params(arm, force))

    def of_type(self, type_):
        return [m for m in self.msgs if m.get_type() == type_]


def odom_paper(m, near=None):
    """(x, y, z, phi, theta, psi) in the paper frame from an ODOMETRY message."""
    x, y, z = frames.ned_to_paper((m.x, m.y, m.z))
    return (x, y, z, *frames.ned_quaternion_to_paper_euler(m.q, near=near))


def child_pids(pid: int) -> list[int]:
    """The direct children of process ``pid`` (Linux /proc)."""
    return [int(c) for c in open(f"/proc/{pid}/task/{pid}/children").read().split()]


def udp_ports(pid: int) -> list[int]:
    """The local ports of process ``pid``'s UDP sockets (Linux /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    lines = open("/proc/net/udp").read().splitlines()[1:]
    return [int(cols[1].split(":")[1], 16) for cols in (line.split() for line in lines) if cols[9] in inodes]


def launch_json(argv, on_mission_start=None, timeout: float = 300.0) -> tuple[int, dict | None, str]:
    """``adrc-sitl launch --json ARGV`` as a child: (exit code, summary, stderr).  ``on_mission_start(launch pid)``
    runs on a thread when the companion says the mission starts (to act on the run while it flies)."""
    import json
    import threading
    p = subprocess.Popen([sys.executable, "-m", "companion.cli", "launch", "--json", *map(str, argv)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list = []
    started = threading.Event()

    def read_err():
        for line in p.stderr:
            lines.append(line)
            if "mission starts" in line and on_mission_start is not None and not started.is_set():
                started.set()
                threading.Thread(target=on_mission_start, args=(p.pid,), daemon=True).start()

    t = threading.Thread(target=read_err, daemon=True)
    t.start()
    try:
        out = p.stdout.read()
        p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    t.join(5)
    try:
        summary = json.loads(out)
    except ValueError:
        summary = None
    return p.returncode, summary, "".join(lines)
