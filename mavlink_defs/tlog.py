"""The one MAVLink telemetry-log (.tlog) writer, in the format pymavlink and MAVProxy read.

Each record is an 8-byte big-endian time stamp in microseconds followed by
one MAVLink frame, as ``mavutil.mavlogfile`` writes and ``mavlogdump.py``
reads.  The stamp is the wall clock (Unix time) at which the frame was sent
or received; in lockstep the messages themselves carry simulation time.
"""
from __future__ import annotations

import struct
import time

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append frames to a .tlog file; ``write`` takes a pymavlink message or raw frame bytes."""

    def __init__(self, path, buffering: int = 1 << 16):
        self.path = str(path)
        self.f = open(self.path, "wb", buffering=buffering)

    def write(self, msg) -> None:
        if self.f is None:
            return
        buf = msg if isinstance(msg, (bytes, bytearray, memoryview)) else msg.get_msgbuf()
        if buf:
            self.f.write(_STAMP.pack(int(time.time() * 1e6)) + bytes(buf))

    def flush(self) -> None:
        if self.f is not None:
            self.f.flush()

    def close(self) -> None:
        if self.f is not None:
            self.f.close()
            self.f = None
