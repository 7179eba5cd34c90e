"""The one MAVLink telemetry-log (.tlog) writer, in the format pymavlink and MAVProxy read.

Each record is an 8-byte big-endian time stamp in microseconds followed by
one MAVLink frame, as ``mavutil.mavlogfile`` writes and ``mavlogdump.py``
reads.  The stamp is the wall clock (Unix time) at which the frame was sent
or received; in lockstep the messages themselves carry simulation time.
"""
from __future__ import annotations

import struct
import time

__all__ = ["TlogWriter", "read_tlog"]

_STAMP = struct.Struct(">Q")


def read_tlog(path):
    """(time stamp in us, message) for every frame of a .tlog, decoded (checksummed) with the project's dialect."""
    import pathlib

    from mavlink_defs.gate import InboundGate
    gate = InboundGate(None, check_values=False)    # a log keeps what was sent, NaN fields included
    data = pathlib.Path(path).read_bytes()
    i, n = 0, len(data)
    while i + 9 <= n:
        t = _STAMP.unpack_from(data, i)[0]
        j = i + 8
        magic = data[j]
        if magic == 0xFD and j + 3 <= n:
            size = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        elif magic == 0xFE and j + 2 <= n:
            size = 8 + data[j + 1]
        else:
            break
        for msg in gate.feed(data[j:j + size]):
            yield t, msg
        i = j + size


class TlogWriter:
    """Append frames to a .tlog file; ``write`` takes a pymavlink message or raw frame bytes.

    ``write`` only stamps the frame and keeps it: the records reach the file at :meth:`commit` (a loop calls
    it when it waits anyway, off the path from a state to its answer), when :data:`PENDING_MAX` are
    waiting, and at :meth:`flush` and :meth:`close`.
    """

    PENDING_MAX = 256

    def __init__(self, path, buffering: int = 1 << 16):
        self.path = str(path)
        self.f = open(self.path, "wb", buffering=buffering)
        self._pending: list = []

    def write(self, msg) -> None:
        if self.f is None:
            return
        buf = msg if isinstance(msg, (bytes, bytearray, memoryview)) else msg.get_msgbuf()
        if buf:
            self._pending.append((int(time.time() * 1e6), bytes(buf)))
            if len(self._pending) >= self.PENDING_MAX:
                self.commit()

    def commit(self) -> None:
        """Write the records kept since the last commit."""
        if self._pending and self.f is not None:
            pack = _STAMP.pack
            self.f.write(b"".join([pack(t) + buf for t, buf in self._pending]))
        self._pending.clear()

    def flush(self) -> None:
        if self.f is not None:
            self.commit()
            self.f.flush()

    def close(self) -> None:
        if self.f is not None:
            self.commit()
            self.f.close()
            self.f = None
