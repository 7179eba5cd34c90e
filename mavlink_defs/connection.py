"""Endpoint URLs and pymavlink connections that speak the project's dialect.

URLs (the pymavlink / MAVProxy forms, MAVLink 2 over UDP):

* ``udpin:HOST:PORT``  - bind HOST:PORT and answer whoever sends to it;
* ``udpout:HOST:PORT`` - send to HOST:PORT (from an ephemeral local port,
  or from a given one on the vehicle side).

:func:`parse_url` validates a URL and raises :class:`EndpointError` (a
``ValueError`` with a one-line message naming the URL) for anything else.
:func:`connect` opens a ``pymavlink.mavutil`` UDP connection whose parser and
encoder are the ``adrc_sitl`` binding (:mod:`mavlink_defs.dialect`), so
ADRC_ESO_STATE decodes and everything in common.xml works as usual; it does
not change pymavlink's process-wide dialect.
"""
from __future__ import annotations

import ipaddress
import math
import os
import socket
import time
from dataclasses import dataclass

from . import dialect

__all__ = ["EndpointError", "Endpoint", "parse_url", "connect", "free_udp_port", "MODES", "INSTANCES", "PEER_TIMEOUT",
           "LOCKSTEP_SPIN", "SpinPolicy", "RECEIVE_BUFFER", "size_receive_buffer"]

MODES = ("udpin", "udpout")
PEER_TIMEOUT = 5.0   # s
# s either end of a lockstep link polls for the other's next message before it sleeps in select: each answers
# in about 50-100 us, and waking a sleeping process costs as much again on this kind of host (20 us in the
# sender's sendto, 40 us more before the woken one runs).  0.3 ms of polling halved the lockstep period (the 10 s
# set-point flight 0.59 -> 0.36 s); 2 ms also rides out most of the host's stalls, after which a process that
# slept paid a wake-up on each side for several periods (median flight of eight alternating launches 0.50 ->
# 0.42 s; 10 ms gave nothing more).  Only lockstep polls (a real-time vehicle's next state is a period away).
LOCKSTEP_SPIN = 0.002
# Polling burns the core it waits on, which is free only on a host with a core to spare: the two lockstep
# processes alternate on about one core, so when more tasks are runnable than the host has cores (both lockstep
# processes counted: the waiting one and the peer it just woke) the wait sleeps in select at once.  On a busy
# two-core host (a test suite on both cores) the x500 mission then takes 9 s of CPU instead of 14 s, and a set of
# launch-heavy test files ran 12 % faster; on an idle host a launch polls as before.
INSTANCES = range(0, 254)   # PX4 SITL instance N flies as system id N + 1 (1..254: 255 is the ground stations')


class SpinPolicy:
    """Whether a lockstep wait may poll (:data:`LOCKSTEP_SPIN`) before it sleeps: while no more tasks are
    runnable than the host has cores (Linux's instantaneous count, ``/proc/loadavg``; elsewhere the one-minute
    load average below cores - 0.5), looked at no more than once a second.  It changes only how soon a process
    sees its peer's answer, never what is answered."""

    def __init__(self, cores: int | None = None, clock=time.monotonic, runnable=None):
        if cores is None:
            cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        self.cores = cores
        self._clock = clock
        self._runnable = runnable or _runnable_tasks
        self._checked = -math.inf
        self._allowed = True

    def allowed(self) -> bool:
        now = self._clock()
        if now - self._checked >= 1.0:
            self._checked = now
            self._allowed = self._runnable() <= self.cores
        return self._allowed


def _runnable_tasks() -> float:
    """Tasks runnable now (the fourth field of /proc/loadavg, "running/total"), or the load average + 0.5 where
    there is none; 0 when neither can be read (then polling stays on)."""
    try:
        with open("/proc/loadavg", "rb") as f:
            return float(f.read().split()[3].split(b"/")[0])
    except (OSError, IndexError, ValueError):
        try:
            return os.getloadavg()[0] + 0.5
        except (OSError, AttributeError):
            return 0.0


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that nobody is bound to now (bind port 0, read it, release it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


class EndpointError(ValueError):
    """An endpoint URL that does not parse, or a socket that cannot be opened for it."""


@dataclass(frozen=True)
class Endpoint:
    mode: str   # "udpin" | "udpout"
    host: str
    port: int

    @property
    def address(self) -> tuple[str, int]:
        return (self.host, self.port)

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_url(url: str, what: str = "endpoint") -> Endpoint:
    """``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` -> :class:`Endpoint`; anything else raises."""
    allowed = "expected udpin:HOST:PORT or udpout:HOST:PORT"
    if not isinstance(url, str):
        raise EndpointError(f"{what} {url!r}: {allowed}")
    parts = url.strip().split(":")
    if len(parts) != 3:
        raise EndpointError(f"{what} {url!r}: {allowed}")
    mode, host, port_s = parts
    if mode not in MODES:
        raise EndpointError(f"{what} {url!r}: unknown scheme {mode!r}; {allowed}")
    if not host:
        raise EndpointError(f"{what} {url!r}: missing HOST; {allowed}")
    try:
        port = int(port_s)
    except ValueError:
        raise EndpointError(f"{what} {url!r}: port {port_s!r} is not an integer") from None
    if not 0 < port < 65536 and not (mode == "udpin" and port == 0):
        raise EndpointError(f"{what} {url!r}: port {port} out of range; allowed 1..65535")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost" and not all(c.isalnum() or c in "-." for c in host):
            raise EndpointError(f"{what} {url!r}: host {host!r} is not an address or a host name") from None
    return Endpoint(mode, host, port)


RECEIVE_BUFFER = 4 << 20    # bytes asked for every socket's receive buffer: a burst, or a stall's backlog, fits


def size_receive_buffer(sock: socket.socket, size: int = RECEIVE_BUFFER) -> int:
    """Ask for a receive buffer of ``size`` bytes (the kernel caps it at net.core.rmem_max); the size granted."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    except OSError:
        pass
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _check_exclusive(ep: Endpoint, url: str, what: str) -> None:
    """Fail before binding when ``ep``'s port is held, also by a socket bound with SO_REUSEADDR (pymavlink's and
    MAVProxy's udpin): pymavlink sets the flag before it binds, so its own bind would share the port."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((ep.host, ep.port))
    except socket.gaierror as exc:
        raise EndpointError(f"{what} {url}: cannot resolve host: {exc.strerror}") from None
    except OSError as exc:
        raise EndpointError(f"{what} {url}: cannot bind: {exc.strerror or exc}") from None
    finally:
        probe.close()


def connect(url: str, source_system: int = 255, source_component: int = 190, what: str = "endpoint"):
    """A ``mavutil.mavudp`` connection for ``url`` using the adrc_sitl dialect (MAVLink 2).

    ``source_component`` defaults to MAV_COMP_ID_MISSIONPLANNER (190), as a
    ground station or offboard script would use.  Binding a port that is in
    use raises :class:`EndpointError` naming the URL.
    """
    from pymavlink import mavutil

    ep = parse_url(url, what)
    mod = dialect.load()
    if ep.mode == "udpin":
        _check_exclusive(ep, url, what)
    try:
        # udpin answers every address it hears from; one silent for PEER_TIMEOUT s is dropped (a stray
        # or hostile sender is not written to for ever; the live peer always stays).
        conn = mavutil.mavudp(f"{ep.host}:{ep.port}", input=(ep.mode == "udpin"),
                              source_system=source_system, source_component=source_component,
                              timeout=PEER_TIMEOUT)
    except socket.gaierror as exc:
        raise EndpointError(f"{what} {url}: cannot resolve host: {exc.strerror}") from None
    except OSError as exc:
        raise EndpointError(f"{what} {url}: cannot open: {exc.strerror or exc}") from None
    if ep.mode == "udpin":
        # pymavlink binds udpin sockets with SO_REUSEADDR, which lets a second socket bind the same port and
        # take its datagrams; cleared, a later bind of the port fails (EADDRINUSE) instead.
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
    size_receive_buffer(conn.port)
    conn.mav = mod.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.mav.robust_parsing = conn.robust_parsing
    conn.WIRE_PROTOCOL_VERSION = mod.WIRE_PROTOCOL_VERSION
    conn.dialect_module = mod
    return conn
