"""Benchmarks of the SITL vehicle over real UDP (called by ``adrc-sitl bench`` and the benchmark tests).

* :func:`bench_lockstep` - a vehicle process in lockstep (paper profile,
  armed in OFFBOARD and hovering: ADRC-GPC attitude loop and RK4 physics
  run every period; T = 5 ms, 1 ms physics step, ODOMETRY every period)
  and a minimal responder in this process that answers every
  ODOMETRY with a hover set-point stamped with its time (pymavlink arms it; the timed runs read
  the socket directly, find ODOMETRY by its message id, take its time stamp from the payload and
  answer with one frame packed by :func:`companion.offboard.step.setpoint_frame`, polling before it
  sleeps as the companion does); reports control periods per wall second and the speed-up over
  real time.  ``streams="default"`` keeps every
  PX4 default stream on both links; ``"odometry"`` turns all but ODOMETRY and
  HEARTBEAT off with SET_MESSAGE_INTERVAL.
* :func:`bench_realtime_jitter` - a real-time vehicle with ODOMETRY at
  200 Hz; reports the receive-time period statistics (median, p99, max
  deviation from 5 ms) and the vehicle's CPU time per wall second
  (``cpu_fraction``: its pacing sleeps in ``select`` to 0.4 ms before each
  period, then polls); the same statistics from the vehicle's own send
  times (its tlog), which leave out this process's wake-ups (``sender_*``), and
  from the kernel's arrival stamps on this process's socket (``SO_TIMESTAMPNS``:
  the pacing and the loopback path, not when this process woke; ``arrival_*``).

Both return plain dicts; figures are wall-clock measurements of this host.
"""
from __future__ import annotations

import math
import os
import select
import socket
import statistics
import struct
import time

from mavlink_defs import adrc_sitl as mavlink

from companion.offboard.step import Setpoint, setpoint_frame
from sim_bridge.bench import percentile
from mavlink_defs.connection import LOCKSTEP_SPIN
from mavlink_defs.dialect import IFLAG_SIGNED, MARKER_V2, SIGNATURE_LEN, send_frame
from mavlink_defs.px4 import BASE_MODE_ARMED, MainMode
from sim_bridge.harness import Client, VehicleProcess, free_udp_port
from sim_bridge.telemetry import MESSAGE_IDS, OFFBOARD_RATES

__all__ = ["bench_lockstep", "bench_realtime_jitter", "run", "main"]


def _start(profile: str, mode: str, extra=()):
    po, pg = free_udp_port(), free_udp_port()
    client = Client(po)
    gcs = Client(pg)
    vp = VehicleProcess(["--profile", profile, mode, "--offboard-url", f"udpout:127.0.0.1:{po}",
                         "--gcs-url", f"udpout:127.0.0.1:{pg}", *extra])
    return vp, client, gcs


def _only_odometry(client: Client) -> None:
    for name, hz in OFFBOARD_RATES.items():
        if name not in ("ODOMETRY", "HEARTBEAT") and hz > 0:
            client.set_interval(MESSAGE_IDS[name], -1)


_ODOMETRY_ID = mavlink.MAVLINK_MSG_ID_ODOMETRY
_STAMP = struct.Struct("<Q")
_HOVER = Setpoint(0, (1.0, 0.0, 0.0, 0.0), 0.05)     # level, thrust = MPC_THR_HOVER of the paper profile


def _odometry_stamps(data: bytes):
    """time_usec of every ODOMETRY frame in one datagram (unsigned MAVLink 2 frames, the bench's link)."""
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == MARKER_V2:
        size = 12 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16) == _ODOMETRY_ID:
            yield _STAMP.unpack_from(data, i + 10)[0]
        i += size


def _respond(client: Client, periods: int) -> float:
    """Answer ``periods`` states with a hover set-point; the wall time it took (from the first state)."""
    sock, mav = client.conn.port, client.mav
    n, t0 = 0, None
    while n < periods:
        end = time.perf_counter() + LOCKSTEP_SPIN
        while True:
            try:
                data, addr = sock.recvfrom(65535)
                break
            except BlockingIOError:
                if time.perf_counter() > end:
                    if not select.select([sock], [], [], 2.0)[0]:
                        raise RuntimeError(f"vehicle stopped sending ODOMETRY (period {n})")
        for stamp in _odometry_stamps(data):
            if t0 is None:
                t0 = time.perf_counter()
            sock.sendto(setpoint_frame(mav, _HOVER._replace(time_boot_ms=stamp // 1000), (1, 1)), addr)
            mav.seq = (mav.seq + 1) % 256
            n += 1
    return time.perf_counter() - t0


def bench_lockstep(periods: int = 6000, streams: str = "default", repeats: int = 3) -> dict:
    """Lockstep speed with a minimal responder; median over ``repeats`` runs of ``periods`` periods."""
    vp, client, gcs = _start("paper", "--lockstep")
    try:
        client.wait("HEARTBEAT", 10)
        client.set_interval(MESSAGE_IDS["ODOMETRY"], 5000)
        if streams == "odometry":
            _only_odometry(client)
        mav = client.mav
        conn = client.conn
        armed = False
        n = 0
        while n < 600:       # warm up, lock, switch to OFFBOARD and arm (pymavlink: the commands and their ACKs)
            m = conn.recv_match(type=["ODOMETRY", "HEARTBEAT"], blocking=True, timeout=2.0)
            if m is None:
                raise RuntimeError(f"vehicle stopped sending ODOMETRY (warm-up, period {n})")
            if m.get_type() == "HEARTBEAT":
                armed = bool(m.base_mode & BASE_MODE_ARMED)
                continue
            send_frame(mav, setpoint_frame(mav, _HOVER._replace(time_boot_ms=m.time_usec // 1000), (1, 1)))
            n += 1
            if n == 200:
                mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, MainMode.OFFBOARD, 0, 0, 0, 0, 0)
            if n == 400:
                mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        if not armed:
            m = client.wait("HEARTBEAT", 2.0, lambda h: h.base_mode & BASE_MODE_ARMED)
            armed = m is not None
        if not armed:
            raise RuntimeError("the vehicle did not arm in OFFBOARD")
        conn.port.setblocking(False)
        rates = [periods / _respond(client, periods) for _ in range(repeats)]
        med = statistics.median(rates)
        return {"bench": "lockstep", "streams": streams, "periods": periods, "repeats": repeats,
                "periods_per_s_median": med, "realtime_factor_median": med * 0.005,
                "periods_per_s_all": rates}
    finally:
        client.close()
        gcs.close()
        vp.stop()


def _cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system) of process ``pid`` so far, from /proc (None where there is none)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")     # utime, stime


def _deviations(stamps) -> dict:
    """Period statistics (ms) of a series of send or receive times (s)."""
    d = [b - a for a, b in zip(stamps, stamps[1:])]
    dev = sorted(abs(x - 0.005) for x in d)
    if not dev:
        return {"samples": 0, "period_median_ms": math.nan, "abs_dev_median_ms": math.nan,
                "abs_dev_p99_ms": math.nan, "abs_dev_max_ms": math.nan}
    return {"samples": len(d), "period_median_ms": statistics.median(d) * 1e3,
            "abs_dev_median_ms": statistics.median(dev) * 1e3, "abs_dev_p99_ms": percentile(dev, 0.99) * 1e3,
            "abs_dev_max_ms": dev[-1] * 1e3}


# Linux's SO_TIMESTAMPNS (<asm-generic/socket.h>; also the control message's type): the kernel stamps each
# datagram with the time it reached the socket (CLOCK_REALTIME, a struct timespec).  Python does not name it.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")     # struct timespec: tv_sec, tv_nsec (C longs for this option)


def _receive_odometry(sock, seconds: float) -> tuple[list[float], list[float]]:
    """ODOMETRY arrival times over ``seconds`` (s): the kernel's, as each datagram reached the socket (empty where
    the kernel does not stamp), and this process's, once it woke up and read it."""
    kernel, woke = [], []
    end = time.perf_counter() + seconds
    while (now := time.perf_counter()) < end:
        if not select.select([sock], [], [], min(0.5, end - now))[0]:
            continue
        data, anc, _, _ = sock.recvmsg(65535, 64)
        t = time.perf_counter()
        stamp = next((_TIMESPEC.unpack_from(d) for level, kind, d in anc
                      if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS), None)
        for _ in _odometry_stamps(data):
            woke.append(t)
            if stamp is not None:
                kernel.append(stamp[0] + stamp[1] * 1e-9)
    return kernel, woke


def bench_realtime_jitter(seconds: float = 5.0) -> dict:
    """ODOMETRY period statistics at 200 Hz in real time, measured at the receiver: as its datagrams reach the
    socket (the kernel's stamps: pacing and loopback, no wake-up of the receiver) and as this process reads them
    (its wake-ups included), and at the sender (the vehicle's own send times, from its tlog: the pacing alone)."""
    import tempfile

    from mavlink_defs.tlog import read_tlog
    with tempfile.TemporaryDirectory() as tmp:
        tlog = f"{tmp}/vehicle.tlog"
        vp, client, gcs = _start("realistic", "--realtime", ("--tlog", tlog))
        try:
            client.wait("HEARTBEAT", 10)
            client.set_interval(MESSAGE_IDS["ODOMETRY"], 5000)
            sock = client.conn.port
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            except OSError:
                pass                           # no kernel stamps here: the arrival figures stay empty
            _receive_odometry(sock, 0.5)       # settle
            cpu0, t0, w0 = _cpu_seconds(vp.proc.pid), time.perf_counter(), time.time()
            arrived, stamps = _receive_odometry(sock, seconds)
            cpu1, t1, w1 = _cpu_seconds(vp.proc.pid), time.perf_counter(), time.time()
        finally:
            client.close()
            gcs.close()
            vp.stop()
        cpu = (cpu1 - cpu0) / (t1 - t0) if cpu0 is not None and cpu1 is not None else math.nan
        # The vehicle's tlog stamps each frame as it is sent (wall clock, us); the offboard link's ODOMETRY.
        sent = [t * 1e-6 for t, m in read_tlog(tlog) if m.get_type() == "ODOMETRY" and w0 <= t * 1e-6 <= w1]
    out = {"bench": "realtime_jitter", **_deviations(stamps), "cpu_fraction": cpu}
    out["sender"] = _deviations(sent)
    out["arrival"] = _deviations(arrived)
    return out


def run(repeat: int = 3) -> dict:
    """The vehicle suite of ``adrc-sitl bench``: medians over ``repeat`` runs (at most 5 per lockstep figure:
    each is 6000 control periods, 30 s of simulation)."""
    n = max(1, min(int(repeat), 5))
    ls = bench_lockstep(streams="default", repeats=n)
    lo = bench_lockstep(streams="odometry", repeats=n)
    rt = bench_realtime_jitter(seconds=5.0)
    return {
        "lockstep_default_streams": {"periods_per_s_median": ls["periods_per_s_median"],
                                     "realtime_factor_median": ls["realtime_factor_median"], "target": 60.0},
        "lockstep_odometry_only": {"periods_per_s_median": lo["periods_per_s_median"],
                                   "realtime_factor_median": lo["realtime_factor_median"], "target": 60.0},
        "realtime_odometry_200hz": {"period_median_ms": rt["period_median_ms"],
                                    "abs_dev_median_ms": rt["abs_dev_median_ms"],
                                    "abs_dev_p99_ms": rt["abs_dev_p99_ms"], "target_p99_ms": 1.0,
                                    "abs_dev_max_ms": rt["abs_dev_max_ms"], "cpu_fraction": rt["cpu_fraction"],
                                    "sender_abs_dev_p99_ms": rt["sender"]["abs_dev_p99_ms"],
                                    "sender_abs_dev_max_ms": rt["sender"]["abs_dev_max_ms"],
                                    "arrival_abs_dev_p99_ms": rt["arrival"]["abs_dev_p99_ms"],
                                    "arrival_abs_dev_max_ms": rt["arrival"]["abs_dev_max_ms"]},
    }


def main(argv=None) -> int:
    import json
    print(json.dumps(run()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
