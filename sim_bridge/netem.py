"""An impaired UDP link between two MAVLink peers: loss, delay, jitter, duplication, reordering, outages.

``adrc-sitl netem --listen HOST:PORT --to HOST:PORT [--loss P] [--delay MS] [--jitter MS] [--duplicate P]
[--reorder P] [--outage START:LENGTH] [--seed S]`` binds ``--listen``; what arrives there goes to ``--to``
from a second socket, and what comes back to that socket goes to the last sender on ``--listen``.  Both
directions get the same impairments, drawn per datagram from one seeded generator (as Linux ``tc netem``
does per packet):

* ``--loss P``: dropped with probability P;
* ``--delay MS`` and ``--jitter MS``: held for delay + U(-jitter, jitter) ms (never below 0);
* ``--duplicate P``: sent twice with probability P;
* ``--reorder P``: with probability P, held one extra delay (+ 1 ms) so that later datagrams overtake it;
* ``--outage START:LENGTH``: everything dropped from START to START + LENGTH seconds after start-up
  (repeatable).

It prints ``READY listen=HOST:PORT to=HOST:PORT`` when bound, runs until SIGTERM or SIGINT, and then one
line of counts.  Only loopback and the addresses given are used; nothing is written to disk.
"""
from __future__ import annotations

import argparse
import heapq
import random
import selectors
import signal
import socket
import sys
import time

__all__ = ["add_arguments", "run", "Impairment", "NetemProxy"]

_UDP_MAX = 65535


class Impairment:
    """The per-datagram decisions (pure but for its seeded generator): a list of delays (s) to send after."""

    def __init__(self, loss=0.0, delay_ms=0.0, jitter_ms=0.0, duplicate=0.0, reorder=0.0, outages=(), seed=0):
        self.loss, self.delay, self.jitter = loss, delay_ms / 1000.0, jitter_ms / 1000.0
        self.duplicate, self.reorder = duplicate, reorder
        self.outages = tuple(outages)
        self.rng = random.Random(seed)

    def decide(self, t: float) -> list[float]:
        """Delays for the copies of a datagram that arrived ``t`` s after start-up (empty: dropped)."""
        if any(start <= t < start + length for start, length in self.outages):
            return []
        rng = self.rng
        if rng.random() < self.loss:
            return []
        copies = 2 if rng.random() < self.duplicate else 1
        out = []
        for _ in range(copies):
            d = self.delay + (rng.uniform(-self.jitter, self.jitter) if self.jitter > 0 else 0.0)
            if self.reorder > 0 and rng.random() < self.reorder:
                d += self.delay + 0.001
            out.append(max(d, 0.0))
        return out


class NetemProxy:
    def __init__(self, listen: tuple[str, int], to: tuple[str, int], impairment: Impairment):
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(listen)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind((listen[0], 0))
        self.front.setblocking(False)
        self.back.setblocking(False)
        self.to = to
        self.imp = impairment
        self.client = None            # last sender on the front socket
        self.queue: list = []         # (due, seq, socket, data, address)
        self.seq = 0
        self.counts = {"in": 0, "dropped": 0, "sent": 0}
        self.t0 = time.monotonic()
        self.stop = False

    @property
    def listen(self):
        return self.front.getsockname()

    def _accept(self, sock, data, dest, now) -> None:
        self.counts["in"] += 1
        delays = self.imp.decide(now - self.t0)
        if not delays:
            self.counts["dropped"] += 1
            return
        for d in delays:
            self.seq += 1
            heapq.heappush(self.queue, (now + d, self.seq, sock, data, dest))

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.front, selectors.EVENT_READ)
        sel.register(self.back, selectors.EVENT_READ)
        try:
            while not self.stop:
                now = time.monotonic()
                while self.queue and self.queue[0][0] <= now:
                    _, _, sock, data, dest = heapq.heappop(self.queue)
                    try:
                        sock.sendto(data, dest)
                        self.counts["sent"] += 1
                    except OSError:
                        pass
                timeout = max(0.0, self.queue[0][0] - now) if self.queue else 0.2
                for key, _ in sel.select(min(timeout, 0.2)):
                    sock = key.fileobj
                    while True:
                        try:
                            data, addr = sock.recvfrom(_UDP_MAX)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        now = time.monotonic()
                        if sock is self.front:
                            self.client = addr
                            self._accept(self.back, data, self.to, now)
                        elif self.client is not None:
                            self._accept(self.front, data, self.client, now)
        finally:
            sel.close()

    def close(self) -> None:
        self.front.close()
        self.back.close()


def _hostport(text: str, flag: str):
    from companion.cli import UsageError
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not sep or not host or not 0 <= p < 65536:
        raise UsageError(f"{flag} {text!r}: expected HOST:PORT")
    return host, p


def _fraction(value: float, flag: str) -> float:
    from companion.cli import UsageError
    if not 0.0 <= value <= 1.0:
        raise UsageError(f"{flag}: value {value!r} out of range; allowed [0, 1]")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", required=True, metavar="HOST:PORT", help="the address the first peer sends to")
    p.add_argument("--to", required=True, metavar="HOST:PORT", help="the second peer")
    p.add_argument("--loss", type=float, default=0.0, metavar="P", help="drop probability per datagram")
    p.add_argument("--delay", type=float, default=0.0, metavar="MS", help="one-way delay, ms")
    p.add_argument("--jitter", type=float, default=0.0, metavar="MS", help="uniform +- jitter on the delay, ms")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P", help="duplication probability")
    p.add_argument("--reorder", type=float, default=0.0, metavar="P", help="reordering probability")
    p.add_argument("--outage", action="append", default=[], metavar="START:LENGTH",
                   help="drop everything for LENGTH s from START s after start-up (repeatable)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")


def run(args) -> int:
    from companion.cli import UsageError
    listen = _hostport(args.listen, "--listen")
    to = _hostport(args.to, "--to")
    for flag in ("loss", "duplicate", "reorder"):
        _fraction(getattr(args, flag), f"--{flag}")
    for flag in ("delay", "jitter"):
        if not getattr(args, flag) >= 0:
            raise UsageError(f"--{flag}: value {getattr(args, flag)!r} out of range; allowed >= 0 ms")
    outages = []
    for item in args.outage:
        start, sep, length = item.partition(":")
        try:
            s, n = float(start), float(length)
        except ValueError:
            s = n = -1.0
        if not sep or s < 0 or n <= 0:
            raise UsageError(f"--outage {item!r}: expected START:LENGTH in seconds (START >= 0, LENGTH > 0)")
        outages.append((s, n))
    imp = Impairment(args.loss, args.delay, args.jitter, args.duplicate, args.reorder, outages, args.seed)
    try:
        proxy = NetemProxy(listen, to, imp)
    except OSError as exc:
        raise UsageError(f"--listen {args.listen}: cannot bind: {exc.strerror or exc}") from None

    def _stop(*_):
        proxy.stop = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        h, p = proxy.listen
        print(f"READY listen={h}:{p} to={to[0]}:{to[1]}", flush=True)
        proxy.run()
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        proxy.close()
    c = proxy.counts
    print(f"netem: {c['in']} datagrams in, {c['dropped']} dropped, {c['sent']} sent", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    from companion.cli import standalone_main
    import sim_bridge.netem as module
    return standalone_main("netem", module, argv)


if __name__ == "__main__":
    sys.exit(main())
