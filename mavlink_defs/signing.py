"""MAVLink 2 message signing: key files, outgoing signatures, and the inbound check of the gate.

The MAVLink signing rules (mavlink.io, "Message Signing"): a 32-byte secret key shared by the
peers; a signed frame carries, after its checksum, a link id (1 byte), a 48-bit timestamp in units
of 10 us since 2015-01-01 00:00:00 UTC, and the first 6 bytes of
SHA-256(key + header + payload + checksum + link id + timestamp).  A receiver keeps the last
timestamp of each stream (link id, system id, component id) and refuses a frame whose timestamp is
not newer (replay); a new stream's first timestamp may be at most one minute behind the receiver's
clock.

Outgoing frames are signed by pymavlink (``MAVLink.signing``, :func:`enable_signing`).  Inbound frames
are checked here, not with pymavlink's ``MAVLink.check_signature``: that one records a stream's
timestamp *before* it compares the signature, so one forged frame with a far-future timestamp would
lock the stream out (every genuine frame after it looks like a replay).  :class:`SignatureCheck`
verifies the signature first and only then advances the stream.

Key files hold the 32 bytes as 64 hexadecimal characters (one line, mode 0600).  ``adrc-sitl keygen
PATH`` writes a random one (:func:`companion.keygen.write_key`); ``--passphrase TEXT`` derives it as MAVProxy's ``signing setup`` does,
SHA-256 of the passphrase, so MAVProxy (``signing key TEXT``) can share it.
"""
from __future__ import annotations

import hashlib
import pathlib
import time
from typing import Callable, Iterable

__all__ = ["KEY_BYTES", "EPOCH_2015", "SigningKeyError", "read_key", "key_from_passphrase",
           "signing_timestamp", "enable_signing", "SignatureCheck", "READ_ONLY"]

KEY_BYTES = 32
EPOCH_2015 = 1420070400            # 2015-01-01 00:00:00 UTC, Unix seconds
NEW_STREAM_WINDOW = 60 * 100_000   # one minute in 10 us units
_SIG_TAIL = 13                     # link id (1) + timestamp (6) + signature (6)


def _ids(*names: str) -> frozenset:
    from . import adrc_sitl as mavlink
    return frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in names)


# With a key every frame must be signed (commands, set-points, parameter and mission writes, ...), except
# these read-only requests when the vehicle is told to answer them unsigned (--unsigned-readonly).
READ_ONLY = _ids("HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST",
                 "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "TIMESYNC", "PING", "SYSTEM_TIME")


class SigningKeyError(ValueError):
    """A key file that cannot be used: one line naming the file and the problem."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` uses: SHA-256 of the UTF-8 passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_key(path) -> bytes:
    """The 32-byte key of a key file; :class:`SigningKeyError` (one line) if it is missing or malformed."""
    p = pathlib.Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"{p}: signing key file not found") from None
    except IsADirectoryError:
        raise SigningKeyError(f"{p}: is a directory, not a signing key file") from None
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot read the signing key: {exc.strerror or exc}") from None
    try:
        text = raw.decode("ascii").strip()
        key = bytes.fromhex(text)
    except (UnicodeDecodeError, ValueError):
        raise SigningKeyError(f"{p}: not a signing key file (expected {2 * KEY_BYTES} hexadecimal characters; "
                              "write one with adrc-sitl keygen)") from None
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"{p}: signing key of {len(key)} bytes; a MAVLink 2 key has {KEY_BYTES}")
    return key


def signing_timestamp(now: float | None = None) -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01 UTC."""
    return int(((time.time() if now is None else now) - EPOCH_2015) * 100_000)


def enable_signing(mav, key: bytes, link_id: int) -> None:
    """Sign every frame ``mav`` (a pymavlink ``MAVLink``) packs from now on, on link ``link_id``."""
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
    mav.signing.sign_outgoing = True


class SignatureCheck:
    """The gate's signing policy (:attr:`mavlink_defs.gate.InboundGate.signing`) for one key.

    A signed frame passes when its signature is the key's and its timestamp is newer than its stream's
    last (a new stream: at most a minute behind this clock).  An unsigned frame passes only if its
    message id is in ``unsigned_ok`` (e.g. the read-only requests a ground station may make unsigned).
    ``sources`` (a set of (system id, component id)) restricts signed frames too: the companion takes
    state only from its vehicle.
    """

    def __init__(self, key: bytes, unsigned_ok: Iterable[int] = (), sources=None,
                 clock: Callable[[], int] = signing_timestamp):
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"signing key of {len(key)} bytes; a MAVLink 2 key has {KEY_BYTES}")
        self.key = bytes(key)
        self.unsigned_ok = frozenset(unsigned_ok)
        self.sources = None if sources is None else frozenset(sources)
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.why = ""          # why the last frame was refused: unsigned, bad signature, replay, source

    def __call__(self, frame: bytes, signed: bool) -> bool:
        v2 = frame[0] == 0xFD
        source = (frame[5], frame[6]) if v2 else (frame[3], frame[4])
        if self.sources is not None and source not in self.sources:
            self.why = "source"
            return False
        if not signed:
            msgid = (frame[7] | (frame[8] << 8) | (frame[9] << 16)) if v2 else frame[5]
            self.why = "" if msgid in self.unsigned_ok else "unsigned"
            return not self.why
        if len(frame) < _SIG_TAIL + 12:
            self.why = "bad signature"
            return False
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            self.why = "bad signature"
            return False
        link_id = frame[-13]
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                self.why = "replay"
                return False
        elif stamp + NEW_STREAM_WINDOW < self.clock():
            self.why = "replay"
            return False
        self.streams[stream] = stamp
        self.why = ""
        return True
