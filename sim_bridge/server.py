"""The SITL vehicle on the wire: two MAVLink 2 UDP links, message handlers, streams, lockstep and real time.

Links (PX4 SITL conventions, ``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``; instance N, system id N+1):

* offboard API link: from local port 14580+N to 127.0.0.1:14540+N;
* GCS link: from local port 18570+N to 127.0.0.1:14550.

Each link sends to its destination and to every peer that has sent it a
valid MAVLink message (several clients at once), and every datagram it
receives passes the single inbound gate (:class:`mavlink_defs.gate.InboundGate`)
before any handler sees it.  Rejections are counted by reason (SYS_STATUS
errors_comm and errors_count1..4) and reported by a STATUSTEXT warning at
most once a second.  The frames a link queues while handling one period or
one burst of input leave in one datagram (PX4 batches its UDP sends too),
except the offboard link's ODOMETRY, which leaves alone the moment it is
packed: in lockstep the companion works on it while the vehicle builds the
period's other streams and writes its logs (:meth:`VehicleServer.commit`).

Lockstep handshake (docs/architecture.md).  Each control period at
simulation time t the vehicle latches its state, publishes the streams that
are due (ODOMETRY with ``time_usec = t``) and, when locked, waits up to
``lockstep_timeout`` wall seconds for a SET_ATTITUDE_TARGET with
``time_boot_ms == t // 1000`` (the companion copies ``time_usec // 1000``
of the ODOMETRY it answers); then it runs the attitude loop on the state at
t with that set-point and integrates to t + T.  The vehicle locks when it
receives a set-point stamped with the time of the ODOMETRY just published,
and unlocks on a timeout; unlocked (before anything streams set-points, or
after the companion stopped) it freewheels, paced by the wall clock at
``freewheel_speed`` so it never spins, and offboard-loss rules run on
simulation time.  Periods without an ODOMETRY on the offboard link (a rate
below 1/T) hold the last set-point and do not wait.  In real time every
period is paced by the wall clock and the newest set-point is used.

Streams are scheduled on simulation time, except the GCS link's
high-rate ones (attitude, position, targets; ``telemetry.WALL_PACED``) in
lockstep, which follow the wall clock: a person watches in wall time, and a
lockstep run at 30x would otherwise flood the ground station.  The state
messages (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, ...) stay on simulation
time, so a ground station sees every mode of a fast run.
"""
from __future__ import annotations

import math
import os
import select
import socket
import time
from collections import Counter, deque

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs import dialect
from mavlink_defs.connection import LOCKSTEP_SPIN, PEER_TIMEOUT, Endpoint, SpinPolicy, size_receive_buffer
from mavlink_defs.gate import InboundGate
from mavlink_defs.signing import READ_ONLY, SignatureCheck, enable_signing
from mavlink_defs.px4 import GCS_LOCAL, GCS_REMOTE, OFFBOARD_LOCAL, OFFBOARD_REMOTE, decode_custom_mode
from mavlink_defs.tlog import TlogWriter
from sim_bridge import telemetry
from sim_bridge.params import decode_value, encode_value
from sim_bridge.truth import TRUTH_COLUMNS
from sim_bridge.vehicle import Vehicle, thrust_body_z
from sim_bridge.vehicle.offboard import check_attitude_target, check_position_target

__all__ = ["LinkError", "Link", "VehicleServer", "default_endpoints"]

_UDP_MAX = 65535
_DATAGRAM_MAX = 1200   # flush queued frames before a datagram outgrows a typical path MTU
RESEND_AFTER = 0.005           # s of wall clock before a lockstep vehicle sends the same ODOMETRY again
RELOCK_WINDOW_MS = 250         # ms of vehicle time: an answer to a state at most this old locks lockstep again
MAX_PEERS = 8                  # learned peers per link (the default destination is always served besides)
MAX_DATAGRAMS = 256            # datagrams handled per link and poll
MAX_STRANGER_DATAGRAMS = 32    # ... of which from senders that are not (yet) peers
_SPIN = 0.0004   # real time: poll without sleeping this long before each period (select overshoots)


class LinkError(OSError):
    """A link's socket cannot be opened (the message names the link and the address)."""


def default_endpoints(instance: int) -> tuple[Endpoint, Endpoint, int, int]:
    """(offboard destination, gcs destination, offboard local port, gcs local port) for instance N."""
    off_remote = OFFBOARD_REMOTE + instance if instance <= 9 else 14549
    return (Endpoint("udpout", "127.0.0.1", off_remote), Endpoint("udpout", "127.0.0.1", GCS_REMOTE),
            OFFBOARD_LOCAL + instance, GCS_LOCAL + instance)


def _bind_host_for(host: str) -> str:
    try:
        return "127.0.0.1" if socket.gethostbyname(host).startswith("127.") else "0.0.0.0"
    except OSError:
        return "0.0.0.0"


class Link:
    """One UDP MAVLink link: a bound socket, a default destination, learned peers, streams."""

    def __init__(self, name: str, local: tuple[str, int], dest: tuple[str, int] | None, mod, sysid: int,
                 compid: int, rates: dict, T_us: int, tlog=None, wall_clock: bool = False):
        self.name = name
        self.wall_clock = wall_clock   # streams scheduled on the wall clock (the GCS link in lockstep)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(local)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{name} link: cannot bind {local[0]}:{local[1]}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        size_receive_buffer(self.sock)
        self.local = self.sock.getsockname()
        self.dest = None
        if dest is not None:
            try:
                self.dest = (socket.gethostbyname(dest[0]), int(dest[1]))
            except OSError as exc:
                self.sock.close()
                raise LinkError(f"{name} link: cannot resolve {dest[0]}: {exc}") from None
        self.mav = mod.MAVLink(None, sysid, compid)
        self.peers: dict = {}
        self._targets = [self.dest] if self.dest else []
        self.T_us = T_us
        self.defaults = {k: _interval(hz) for k, hz in rates.items()}
        self.intervals = dict(self.defaults)
        self.next_due = {k: 0 for k in rates}
        self.tlog = tlog
        self.sent = 0
        self.received = 0
        self.dropped = 0         # datagrams of strangers beyond the per-poll budget, not parsed
        self.expired_at = 0.0
        self.sent_by_name: Counter = Counter()
        self.forwarded: Counter = Counter()       # frames of other components passed on (forward)
        self._out: list = []
        self._out_len = 0
        self.next_any = 0   # earliest due time of any stream (skip the table until then)

    def add_peer(self, addr, now: float) -> None:
        """Note a sender of valid frames as a peer (telemetry goes to it too).  Peers silent for PEER_TIMEOUT s
        expire; at most MAX_PEERS are kept (a new sender is not added while the table is full of live ones),
        so one frame each from many senders cannot multiply the telemetry."""
        if addr in self.peers:
            self.peers[addr] = now
            return
        if len(self.peers) >= MAX_PEERS:
            self.expire(now)
            if len(self.peers) >= MAX_PEERS:
                return
        self.peers[addr] = now
        if addr != self.dest:
            self._targets.append(addr)

    def expire(self, now: float) -> None:
        self.expired_at = now
        old = [a for a, seen in self.peers.items() if now - seen > PEER_TIMEOUT]
        if old:
            for a in old:
                del self.peers[a]
            self._targets = ([self.dest] if self.dest else []) + [a for a in self.peers if a != self.dest]

    def send(self, msg) -> None:
        """Queue ``msg``; queued frames leave in one datagram at :meth:`flush` (as PX4 batches UDP sends)."""
        self.send_frame(msg.pack(self.mav), msg.msgname)

    def send_frame(self, buf: bytes, name: str) -> None:
        """Queue a frame packed for this link's MAVLink (its sequence number is then taken)."""
        mav = self.mav
        mav.seq = (mav.seq + 1) & 0xFF
        self.sent += 1
        self.sent_by_name[name] += 1
        self._queue(buf)

    def forward(self, buf: bytes, name: str) -> None:
        """Queue a frame another component packed (its sequence number is its own)."""
        self.forwarded[name] += 1
        self._queue(buf)

    def _queue(self, buf: bytes) -> None:
        self._out.append(buf)
        self._out_len += len(buf)
        if self.tlog is not None:
            self.tlog.write(buf)
        if self._out_len >= _DATAGRAM_MAX:
            self.flush()

    def flush(self) -> None:
        if not self._out:
            return
        data = b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        sendto = self.sock.sendto
        for addr in self._targets:
            try:
                sendto(data, addr)
            except OSError:
                pass  # a peer that went away, a full buffer: UDP drops

    def set_interval(self, name: str, interval_us: float) -> None:
        if interval_us == 0:
            self.intervals[name] = self.defaults.get(name, 0)
        elif interval_us < 0:
            self.intervals[name] = 0
        else:
            self.intervals[name] = max(int(interval_us), self.T_us)
        self.next_due[name] = 0
        self.next_any = 0

    def close(self) -> None:
        self.sock.close()


def _interval(hz: float) -> int:
    return 0 if hz <= 0 else int(round(1e6 / hz))




class VehicleServer:
    """Bind the links, then run the vehicle until stopped (:meth:`serve`)."""

    def __init__(self, vehicle: Vehicle, offboard: Endpoint, gcs: Endpoint, offboard_local: tuple[str, int] | None,
                 gcs_local: tuple[str, int] | None, lockstep: bool = True, tlog_path: str | None = None,
                 truth_path: str | None = None, signing_key: bytes | None = None, unsigned_readonly: bool = False,
                 gcs_tlog_path: str | None = None):
        """``tlog_path``: the log of both links, or with ``gcs_tlog_path`` of the offboard link alone and the GCS
        link's in its own file (in lockstep the two run on different clocks: the offboard link's streams on
        simulated time, the GCS link's high-rate ones on the wall clock)."""
        self.v = vehicle
        self.mod = dialect.load()
        self.lockstep = lockstep
        self.tlog = None
        self.gcs_tlog = None
        self.links: list[Link] = []
        self._pending_rejects: Counter = Counter()
        self._last_warn = -math.inf
        self._last_reject = ""
        self._wall0 = time.monotonic()
        self._refused_stamp = -1
        # (sysid, compid) -> (last accepted stamp, vehicle time it came, whether it answered one of our latest states)
        self._sp_sources: dict = {}
        self.gate = InboundGate(vehicle.sysid, vehicle.compid, self.mod, on_reject=self._on_reject)
        self.gate.add_validator("SET_ATTITUDE_TARGET", self._validate_setpoint)
        self.gate.add_validator("SET_POSITION_TARGET_LOCAL_NED", self._validate_setpoint)
        self._refusals: dict = {}          # (message, reason) -> wall time of its last STATUSTEXT
        vehicle.boot_unix_us = int(time.time() * 1e6) - vehicle.t_us
        self._mission_link: Link | None = None   # the link of the mission upload in progress
        vehicle.rx_rejected = self.gate.rejected
        self.truth = None
        self._truth_rows: list = []
        # Sockets first, files after: a port that cannot be bound leaves no empty log behind.
        try:
            self.offboard = self._open("offboard", offboard, offboard_local, telemetry.OFFBOARD_RATES)
            self.gcs = self._open("gcs", gcs, gcs_local, telemetry.GCS_RATES)
        except LinkError:
            self.close()
            raise
        if signing_key is not None:
            # MAVLink 2 signing (mavlink_defs.signing): commanding messages only signed with the key; the
            # read-only requests unsigned only if asked; every frame sent signed (link ids 1, 2).
            self.gate.signing = SignatureCheck(signing_key, READ_ONLY if unsigned_readonly else ())
            for link_id, link in enumerate(self.links, start=1):
                enable_signing(link.mav, signing_key, link_id)
        try:
            if tlog_path:
                self.tlog = TlogWriter(tlog_path)
                for link in self.links:
                    link.tlog = self.tlog
            if gcs_tlog_path:
                self.gcs_tlog = self.gcs.tlog = TlogWriter(gcs_tlog_path)
            if truth_path:
                self.truth = open(truth_path, "w", buffering=1 << 16)
                self.truth.write(",".join(TRUTH_COLUMNS) + "\n")
                vehicle.truth_sink = self._write_truth
        except OSError as exc:
            self.close()
            flag = ("--tlog" if tlog_path and self.tlog is None else
                    "--gcs-tlog" if gcs_tlog_path and self.gcs_tlog is None else "--truth-csv")
            raise LinkError(f"{flag} {exc.filename}: cannot write: {exc.strerror}") from None
        self.locked = False
        self.lock_timeouts = 0
        self.stale_answers = 0        # set-points refused: answers to states older than COM_OF_LOSS_T
        self.resends = 0              # ODOMETRY sent again while waiting for its set-point (loss recovery)
        self._unlocked_at_ms = -1     # stamp of the period lockstep timed out at, while free-running
        self._odom_stamps: deque = deque(maxlen=256)   # time_boot_ms of the latest ODOMETRY published (1.3 s at 200 Hz)
        self.periods = 0
        self.handlers = {
            "SET_ATTITUDE_TARGET": self._h_setpoint, "COMMAND_LONG": self._h_command_long,
            "COMMAND_INT": self._h_command_int, "PARAM_REQUEST_LIST": self._h_param_list,
            "PARAM_REQUEST_READ": self._h_param_read, "PARAM_SET": self._h_param_set,
            "SET_MODE": self._h_set_mode, "TIMESYNC": self._h_timesync, "PING": self._h_ping,
            "SET_POSITION_TARGET_LOCAL_NED": self._h_position_target, "ADRC_ESO_STATE": self._h_forward,
        }
        for name in ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_COUNT",
                     "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK"):
            self.handlers[name] = self._h_mission

    def _open(self, name, ep: Endpoint, local, rates) -> Link:
        if ep.mode == "udpin":
            loc, dest = (ep.host, ep.port), None
        else:
            loc = local if local is not None else (_bind_host_for(ep.host), 0)
            dest = ep.address
        link = Link(name, loc, dest, self.mod, self.v.sysid, self.v.compid, rates, self.v.T_us, self.tlog,
                    wall_clock=(name == "gcs" and self.lockstep))
        self.links.append(link)
        return link

    def stats_line(self) -> str:
        """What the links went through, for the vehicle's log at exit."""
        rejected = ", ".join(f"{k} {n}" for k, n in self.gate.rejected.most_common()) or "none"
        return (f"vehicle: {self.periods} periods; lockstep timeouts {self.lock_timeouts}, states sent again "
                f"{self.resends}; stale set-points refused {self.stale_answers}; strangers' datagrams dropped unread "
                f"{sum(link.dropped for link in self.links)}; rejected inbound: {rejected}")

    def ready_line(self) -> str:
        o, g = self.offboard.local, self.gcs.local
        return f"READY sysid={self.v.sysid} offboard={o[0]}:{o[1]} gcs={g[0]}:{g[1]}"

    def _write_truth(self, t_us: int, s) -> None:
        self._truth_rows.append((t_us, s[0], s[1], s[2], s[3], s[4], s[5], *self.v.drag_force(),
                                 *self.v.attitude_disturbance(), *self.v.attitude_disturbance_estimate()))

    def commit(self) -> None:
        """Write what the period logged (tlog records, truth rows): called while the loop waits anyway."""
        for log in (self.tlog, self.gcs_tlog):
            if log is not None:
                log.commit()
        rows = self._truth_rows
        if rows and self.truth is not None:
            self.truth.write("".join([f"{r[0]}," + ",".join(map(repr, r[1:])) + "\n" for r in rows]))
        rows.clear()

    def close(self) -> None:
        self.v.params.flush()        # the last parameter changes reach their file before the process ends
        for link in self.links:
            link.close()
        self.links = []
        for log in (self.tlog, self.gcs_tlog):
            if log is not None:
                log.close()
        self.tlog = self.gcs_tlog = None
        if getattr(self, "truth", None) is not None:
            self.commit()
            self.v.truth_sink = None
            self.truth.close()
            self.truth = None

    # ------------------------------------------------------------------ inbound
    def _on_reject(self, reason, detail, source) -> None:
        self._pending_rejects[reason] += 1
        self._last_reject = detail

    def _validate_setpoint(self, msg):
        why = self._check_setpoint(msg)
        if why:
            self._refused_stamp = msg.time_boot_ms   # an answer, though unusable: lockstep need not wait on
            self._refusal(msg.msgname, why)
        return why

    def _refusal(self, name: str, why: str) -> None:
        """A STATUSTEXT naming the refused set-point and why, once a second per (message, reason)."""
        now = time.monotonic()
        key = (name, why)
        if now - self._refusals.get(key, -math.inf) < 1.0:
            return
        if len(self._refusals) > 64:
            self._refusals.clear()
        self._refusals[key] = now
        short = name.replace("_LOCAL_NED", "").replace("SET_", "")   # 50 characters: the reason matters most
        self.v.event(f"{short}: {why}", mavlink.MAV_SEVERITY_WARNING)

    def _check_setpoint(self, msg):
        last = self._sp_sources.get((msg.get_srcSystem(), msg.get_srcComponent()))
        age_ms = self.v.t_us // 1000 - msg.time_boot_ms
        if last is not None and last[2] and age_ms > self.v.params.get("COM_OF_LOSS_T") * 1e3:
            # From a sender whose last set-point answered one of our latest states (its stamps are our clock):
            # an answer to a state older than the offboard timeout, the backlog a stalled sender replays.  (An
            # offboard script stamps with its own clock: its set-points answer no recent state of ours, and it
            # is not judged so.)
            self.stale_answers += 1
            return f"stale: answers the state of {age_ms} ms ago"
        if last is not None and msg.time_boot_ms < last[0] and \
                self.v.t_us - last[1] < self.v.params.get("COM_OF_LOSS_T") * 1e6:
            # Older than this sender's last one while its stream is live: queued or replayed history.  (Stamps
            # are the sender's clock, as in PX4; a sender that restarts after a loss starts a new stream.)
            return f"stale: stamped {msg.time_boot_ms} ms, older than the sender's last ({last[0]} ms)"
        if msg.msgname == "SET_POSITION_TARGET_LOCAL_NED":
            return check_position_target(msg)
        return check_attitude_target(msg, self.v.prof.reverse_thrust, thrust_body_z)

    def poll(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for datagrams and handle them; True if any arrived."""
        socks = [link.sock for link in self.links]
        try:
            r, _, _ = select.select(socks, [], [], max(timeout, 0.0))
        except InterruptedError:
            return False
        if not r:
            return False
        for link in self.links:
            if link.sock in r:
                self._drain(link)
        self.flush()
        return True

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    def _drain(self, link: Link) -> None:
        """Handle what has arrived on ``link``, at most MAX_DATAGRAMS per call (the rest waits for the next
        poll: a flood cannot hold the control period); datagrams from senders that are not peers count
        against a smaller budget, so a flood of strangers cannot crowd the peers out either."""
        feed = self.gate.feed
        recv = link.sock.recvfrom
        handlers = self.handlers
        tlog = link.tlog
        peers = link.peers
        now = time.monotonic()
        if now - link.expired_at > 1.0:
            link.expire(now)
        strangers = 0
        for _ in range(MAX_DATAGRAMS):
            try:
                data, addr = recv(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on some systems
            link.received += 1
            if addr not in peers and addr != link.dest:
                strangers += 1
                if strangers > MAX_STRANGER_DATAGRAMS:
                    link.dropped += 1
                    continue
            msgs = feed(data, addr)
            if not msgs:
                continue
            link.add_peer(addr, now)
            for msg in msgs:
                if tlog is not None:
                    tlog.write(msg)
                h = handlers.get(msg.msgname)
                if h is not None:
                    h(msg, link)

    # ------------------------------------------------------------------ handlers
    def _ack(self, link: Link, msg, command: int, result: int) -> None:
        link.send(self.mod.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                       msg.get_srcComponent()))

    def _h_forward(self, msg, link) -> None:
        """A companion's message for the ground stations (its position loop's ADRC_ESO_STATE): passed on as it
        came, its own system, component, sequence and signature kept (PX4's MAVLink forwarding)."""
        if link.name != "offboard" or (msg.get_srcSystem(), msg.get_srcComponent()) == (self.v.sysid, self.v.compid):
            return              # only from the offboard side, and never a frame posing as the vehicle's own
        for other in self.links:
            if other.name == "gcs":
                other.forward(bytes(msg.get_msgbuf()), msg.msgname)

    def _h_setpoint(self, msg, link) -> None:
        if self._new_setpoint(msg):
            self.v.on_setpoint(msg)

    def _h_position_target(self, msg, link) -> None:
        if self._new_setpoint(msg):
            self.v.on_position_target(msg)

    def _new_setpoint(self, msg) -> bool:
        """Note an accepted set-point's sender and stamp; False for the same set-point again."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        last = self._sp_sources.get(src)
        if last is not None and last[0] == msg.time_boot_ms == self.v.sp_stamp_ms:
            return False                      # the same set-point again (an answer to a repeated ODOMETRY)
        if src not in self._sp_sources and len(self._sp_sources) >= MAX_PEERS:
            self._sp_sources.clear()          # bounded: many one-off senders cannot grow the table
        answers = (self.v.t_us // 1000 - msg.time_boot_ms <= RELOCK_WINDOW_MS
                   and msg.time_boot_ms in self._odom_stamps)
        self._sp_sources[src] = (msg.time_boot_ms, self.v.t_us, answers)
        return True

    def _h_command_long(self, msg, link) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, link, msg.command, p)

    def _h_command_int(self, msg, link) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, link, msg.command, p)

    def _command(self, msg, link: Link, cmd: int, p: tuple) -> None:
        v = self.v
        send_after = []
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = self._stream_name(p[0])
            if name is None:
                result = mavlink.MAV_RESULT_FAILED
            else:
                iv = link.intervals.get(name, 0)
                send_after.append(self.mod.MAVLink_message_interval_message(telemetry.MESSAGE_IDS[name],
                                                                            iv if iv > 0 else -1))
                result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = self._message_name(p[0])
            if name is None:
                result = mavlink.MAV_RESULT_DENIED
            else:
                send_after.append(telemetry.BUILDERS[name](v, self.mod))
                result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] == 1:
                send_after.append(telemetry.autopilot_version(v, self.mod))
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            send_after.append(telemetry.protocol_version(v, self.mod))
            result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            send_after.append(telemetry.home_position(v, self.mod))
            result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = v.command(int(cmd), p)
        self._ack(link, msg, cmd, result)
        for m in send_after:
            link.send(m)
        self._flush_events()

    @staticmethod
    def _message_name(msgid) -> str | None:
        return telemetry.MESSAGE_NAMES.get(int(msgid)) if math.isfinite(msgid) else None

    def _stream_name(self, msgid) -> str | None:
        name = self._message_name(msgid)
        return name if name in telemetry.OFFBOARD_RATES else None

    def _set_interval(self, link: Link, msgid, interval) -> int:
        name = self._stream_name(msgid)
        if name is None or not math.isfinite(interval):
            return mavlink.MAV_RESULT_FAILED
        if name == "HEARTBEAT":
            return mavlink.MAV_RESULT_DENIED  # PX4 sends HEARTBEAT at a fixed 1 Hz
        if interval < -1 or interval > 2 ** 31 - 1:   # MESSAGE_INTERVAL reports it as int32 microseconds
            return mavlink.MAV_RESULT_DENIED
        link.set_interval(name, interval)
        return mavlink.MAV_RESULT_ACCEPTED

    def _param_value(self, name: str, index: int):
        spec = self.v.params.specs[index]
        return self.mod.MAVLink_param_value_message(name.encode(), encode_value(spec, self.v.params.get(name)),
                                                    spec.type, len(self.v.params), index)

    def _h_param_list(self, msg, link) -> None:
        for i, spec in enumerate(self.v.params.specs):
            link.send(self._param_value(spec.name, i))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, (bytes, bytearray)):
            raw = bytes(raw).split(b"\x00")[0].decode("ascii", "replace")
        return str(raw).split("\x00")[0]

    def _h_param_read(self, msg, link) -> None:
        store = self.v.params
        if msg.param_index >= 0:
            if msg.param_index < len(store):
                link.send(self._param_value(store.specs[msg.param_index].name, msg.param_index))
            return
        name = self._param_name(msg.param_id)
        i = store.index.get(name)
        if i is not None:
            link.send(self._param_value(name, i))

    def _h_param_set(self, msg, link) -> None:
        v = self.v
        name = self._param_name(msg.param_id)
        i = v.params.index.get(name)
        if i is None:
            self._warn(f"Param {name[:16]}: unknown parameter")
            return
        spec = v.params.specs[i]
        try:
            value = decode_value(spec, msg.param_value, msg.param_type)
            err = v.set_param(name, value) if math.isfinite(value) else "not a finite number"
        except ValueError as exc:
            err = str(exc)
        if err:
            self._warn(f"{name}: {err}")
        out = self._param_value(name, i)
        for lk in self.links:
            lk.send(out)

    def _h_set_mode(self, msg, link) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return
        self.v.request_mode(*decode_custom_mode(msg.custom_mode))
        self._flush_events()

    def _h_mission(self, msg, link) -> None:
        """The mission protocol (:mod:`sim_bridge.vehicle.mission_protocol`); answers go back on the same link."""
        ms = self.v.missions
        version, current = ms.version, ms.current
        for out in ms.handle(msg, time.monotonic()):
            link.send(out)
        if ms.upload is not None and ms.upload.partner == (msg.get_srcSystem(), msg.get_srcComponent()):
            self._mission_link = link      # the upload's retries go to its partner's link (not a denied one's)
        self._mission_notices()
        if ms.version != version or ms.current != current:
            self.v.mission_changed = True
        self._flush_events()

    def _mission_notices(self) -> None:
        """The mission manager's notices as STATUSTEXT warnings."""
        ms = self.v.missions
        for text in ms.notices:
            self.v.event(text, mavlink.MAV_SEVERITY_WARNING)
        ms.notices.clear()

    def _mission_tick(self) -> None:
        """The upload's retries and timeout, and MISSION_ITEM_REACHED / MISSION_CURRENT when they change."""
        v = self.v
        ms = v.missions
        if ms.upload is not None and self._mission_link is not None:
            for out in ms.tick(time.monotonic()):
                self._mission_link.send(out)
            self._mission_notices()
        if v.mission_reached or v.mission_changed:
            msgs = [self.mod.MAVLink_mission_item_reached_message(seq) for seq in v.mission_reached]
            msgs.append(telemetry.mission_current(v, self.mod))
            v.mission_reached.clear()
            v.mission_changed = False
            for link in self.links:
                for m in msgs:
                    link.send(m)

    def _h_timesync(self, msg, link) -> None:
        if msg.tc1 == 0:
            # tc1 = our (simulation) time in ns; never 0, which would read as a request
            link.send(self.mod.MAVLink_timesync_message(max(self.v.t_us * 1000, 1), msg.ts1))

    def _h_ping(self, msg, link) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            link.send(self.mod.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))

    # ------------------------------------------------------------------ outbound
    def _warn(self, text: str) -> None:
        self.v.event(text, mavlink.MAV_SEVERITY_WARNING)
        self._flush_events()

    def _flush_events(self) -> None:
        events = self.v.drain_events()
        if not events:
            return
        for ev in events:
            m = self.mod.MAVLink_statustext_message(ev.severity, ev.text.encode()[:50], 0, 0)
            for link in self.links:
                link.send(m)

    def _reject_warning(self) -> None:
        if not self._pending_rejects:
            return
        now = time.monotonic()
        if now - self._last_warn < 1.0:
            return
        self._last_warn = now
        total = sum(self._pending_rejects.values())
        top = ", ".join(f"{k} {n}" for k, n in self._pending_rejects.most_common(2))
        self._pending_rejects.clear()
        self.v.event(f"Rejected {total} inbound: {top}", mavlink.MAV_SEVERITY_WARNING)
        self.v.event(f"last: {self._last_reject}", mavlink.MAV_SEVERITY_WARNING)

    def publish(self) -> bool:
        """Send every stream that is due at the current time; True if ODOMETRY went out on the offboard link."""
        v = self.v
        t_sim = v.t_us
        t_wall = None
        odom = False
        builders = telemetry.BUILDERS
        frame_builders = telemetry.FRAME_BUILDERS
        mod = self.mod
        for link in self.links:
            wall = link.wall_clock
            if wall:
                if t_wall is None:
                    t_wall = int((time.monotonic() - self._wall0) * 1e6)
            elif t_sim < link.next_any:
                continue
            due = link.next_due
            nxt = None
            for name, iv in link.intervals.items():
                if iv <= 0:
                    continue
                t = t_wall if wall and name in telemetry.WALL_PACED else t_sim
                d = due[name]
                if t >= d:
                    nd = d + iv
                    due[name] = d = nd if nd > t else t + iv
                    fb = frame_builders.get(name)
                    if fb is not None:
                        link.send_frame(fb(v, link.mav), name)
                    else:
                        link.send(builders[name](v, mod))
                    if name == "ODOMETRY" and link is self.offboard:
                        odom = True
                        link.flush()     # the state leaves at once: the companion works while the rest is built
                if not wall and (nxt is None or d < nxt):
                    nxt = d
            link.next_any = nxt if nxt is not None else 1 << 62
        return odom

    # ------------------------------------------------------------------ the loop
    def serve(self, max_periods: int | None = None, freewheel_speed: float | None = None) -> None:
        """Run until interrupted (or for ``max_periods`` control periods)."""
        v = self.v
        speed = v.cfg.freewheel_speed if freewheel_speed is None else freewheel_speed
        timeout = v.cfg.lockstep_timeout
        anchor_wall = time.monotonic()
        anchor_t = v.t_us
        lockstep = self.lockstep
        spin_policy = SpinPolicy()      # polls for the answer only while the host has a core to spare
        n = 0
        while max_periods is None or n < max_periods:
            n += 1
            v.begin_period()
            odom = self.publish()
            if odom:
                self._odom_stamps.append(v.t_us // 1000)
            self._mission_tick()
            self._reject_warning()
            self._flush_events()
            self.flush()
            self.commit()
            t_ms = v.t_us // 1000
            if lockstep and self.locked and odom:
                # Wait for the set-point stamped t.  A lost ODOMETRY or set-point is recovered in milliseconds:
                # the same ODOMETRY goes out again every RESEND_AFTER s (the companion answers a repeated state
                # with the same set-point), so loss costs wall time, never the result.
                now = time.monotonic()
                deadline = now + timeout
                resend_at = now + RESEND_AFTER
                spin_until = now + LOCKSTEP_SPIN if spin_policy.allowed() else now
                while v.sp_stamp_ms != t_ms and self._refused_stamp != t_ms:
                    now = time.monotonic()
                    remaining = deadline - now
                    if remaining <= 0:
                        self.locked = False
                        self.lock_timeouts += 1
                        self._unlocked_at_ms = t_ms
                        anchor_wall, anchor_t = time.monotonic(), v.t_us
                        self._warn(f"Lockstep: no set-point for {timeout:g} s; free-running")
                        break
                    if now >= resend_at:
                        self.offboard.send(telemetry.odometry(v, self.mod))
                        self.offboard.flush()
                        self.resends += 1
                        resend_at = now + RESEND_AFTER
                    if now < spin_until:
                        # The answer usually comes within LOCKSTEP_SPIN: do not sleep for it, but leave the core
                        # to any other runnable process (a loaded host keeps its latency).
                        if not self.poll(0.0):
                            os.sched_yield()
                        continue
                    self.poll(min(remaining, max(resend_at - now, 0.0)))
            else:
                sp = speed if lockstep else 1.0
                wake = anchor_wall + (v.t_us + v.T_us - anchor_t) / 1e6 / sp
                while True:
                    now = time.monotonic()
                    if lockstep and odom and (v.sp_stamp_ms == t_ms or (
                            v.sp_stamp_ms > self._unlocked_at_ms and t_ms - v.sp_stamp_ms <= RELOCK_WINDOW_MS
                            and v.sp_stamp_ms in self._odom_stamps)):
                        # Locked: an answer to this state, or to any state published lately (within
                        # RELOCK_WINDOW_MS, and after a lock timeout since it): a link slower than one period must
                        # not leave lockstep running as real time, at the start nor after a timeout; a backlog
                        # of answers to older states (a sender that stalled) does not lock.  (A set-point stamped on another clock,
                        # as an offboard script's, answers no state: it does not lock.)
                        if not self.locked and self._unlocked_at_ms >= 0:
                            self._warn("Lockstep: set-points are back; locked")
                        self.locked = True
                        self._unlocked_at_ms = -1
                        break
                    if now >= wake:
                        if now - wake > 0.25:  # fell far behind (stopped process, slow host): re-anchor
                            anchor_wall, anchor_t = now, v.t_us + v.T_us
                        break
                    rem = wake - now
                    if lockstep:
                        self.poll(rem)
                    elif rem > _SPIN:
                        self.poll(rem - _SPIN)   # sleep, then poll the last _SPIN seconds for a punctual period
                    else:
                        self.poll(0.0)
                if lockstep and self.locked:
                    anchor_wall, anchor_t = time.monotonic(), v.t_us + v.T_us
            if not (lockstep and self.locked):
                self.poll(0.0)   # drain whatever else is waiting (commands, params) without blocking
            v.step()
            self.periods += 1
