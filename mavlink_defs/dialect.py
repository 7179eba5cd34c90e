"""The project's MAVLink dialect: ``adrc_sitl.xml`` (common.xml plus ADRC_ESO_STATE) and its binding.

The binding ``mavlink_defs/adrc_sitl.py`` is generated from the XML by
pymavlink's own generator (``pymavlink.generator.mavgen``, Python 3, MAVLink
2) and committed; it is never edited by hand.  Regenerate it with::

    python -m mavlink_defs.dialect            # rewrite mavlink_defs/adrc_sitl.py
    python -m mavlink_defs.dialect --check    # exit 1 if the committed file is stale

``common.xml`` (and the files it includes) are taken from the installed
pymavlink (``pymavlink/dialects/v20``), so the binding always matches the
pymavlink that parses it on the other end of a link.

:func:`load` returns the binding with a C-speed CRC installed: the generated
code computes CRC-16/MCRF4XX (the MAVLink X.25 checksum) in a Python loop
unless the ``fastcrc`` package (a dependency) is present; :func:`mcrf4xx` is
fastcrc's, or where its wheel is missing the same checksum from
:func:`binascii.crc_hqx` (the unreflected CCITT CRC) by reflecting the bytes
and the result (:func:`mcrf4xx_binascii`, ten times slower).

It also installs the hot-path codec every control period goes through (two
messages per period and link in lockstep): a frame packer
(``MAVLink_message._pack``) and a decoder (``MAVLink.decode``) that do what
the generated ones do with the per-message layout computed once and without
the header, checksum and hash objects they build per frame.  Their frames
and messages are the generated code's byte for byte and field by field,
signed frames included (``tests/test_codec.py`` compares them on every
message the vehicle and the companion send); anything they do not cover
(MAVLink 1, ``MAVLINK_IGNORE_CRC``, a decoder holding a signing key,
malformed frames) is handed to the generated code unchanged.
"""
from __future__ import annotations

import argparse
import binascii
import contextlib
import hashlib
import io
import os
import pathlib
import shutil
import struct
import sys
import tempfile


__all__ = ["XML_PATH", "BINDING_PATH", "DIALECT_NAME", "generate_source", "regenerate", "is_current",
           "mcrf4xx", "mcrf4xx_binascii", "load", "frame_v2", "frame_packer", "send_frame", "MARKER_V1",
           "MARKER_V2", "IFLAG_SIGNED", "SIGNATURE_LEN"]

DIALECT_NAME = "adrc_sitl"
# MAVLink's framing constants (mavlink.io, "Serialization" and "Message Signing"; the binding's PROTOCOL_MARKER_V1,
# PROTOCOL_MARKER_V2, MAVLINK_IFLAG_SIGNED and MAVLINK_SIGNATURE_BLOCK_LEN, tests/test_codec.py compares them),
# written out so that framing code needs no 1.8 MB binding imported: the markers, the signed-frame flag and the
# signature's length, and the MAVLink 2 header (marker, length, incompat and compat flags, sequence, system,
# component, message id).
MARKER_V1, MARKER_V2 = 0xFE, 0xFD
IFLAG_SIGNED, SIGNATURE_LEN = 0x01, 13
_HDR2 = struct.Struct("<BBBBBBBHB")
HERE = pathlib.Path(__file__).resolve().parent
XML_PATH = HERE / f"{DIALECT_NAME}.xml"
BINDING_PATH = HERE / f"{DIALECT_NAME}.py"

_REVERSE = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REVERSE[x & 0xFF] << 8) | _REVERSE[x >> 8]


def mcrf4xx_binascii(buf, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``buf`` continuing from ``crc`` (the MAVLink checksum), in C via binascii."""
    return _rev16(binascii.crc_hqx(bytes(buf).translate(_REVERSE), _rev16(crc)))


try:       # the same checksum from fastcrc (a tenth of the time), where its wheel is installed
    from fastcrc.crc16 import mcrf4xx
except ImportError:       # pragma: no cover - the dependency is declared; a platform without its wheel
    mcrf4xx = mcrf4xx_binascii


def _pymavlink_v20_dir() -> pathlib.Path:
    import pymavlink
    return pathlib.Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _included_files(xml: pathlib.Path, search: pathlib.Path) -> list[str]:
    """Names of the XML files ``xml`` includes, transitively, found in ``search``."""
    import re
    seen: list[str] = []
    todo = [xml]
    while todo:
        text = todo.pop().read_text(encoding="utf-8")
        for name in re.findall(r"<include>\s*([^<\s]+)\s*</include>", text):
            if name not in seen:
                seen.append(name)
                todo.append(search / name)
    return seen


def generate_source(xml_path: str | os.PathLike = XML_PATH) -> str:
    """Run pymavlink's mavgen on the dialect XML and return the generated Python source."""
    from pymavlink.generator import mavgen, mavparse

    xml_path = pathlib.Path(xml_path)
    v20 = _pymavlink_v20_dir()
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = pathlib.Path(tmp)
        shutil.copy(xml_path, tmpdir / xml_path.name)
        for name in _included_files(xml_path, v20):
            shutil.copy(v20 / name, tmpdir / name)
        out = tmpdir / f"{xml_path.stem}.py"
        opts = mavgen.Opts(str(out), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        with contextlib.redirect_stdout(io.StringIO()):
            ok = mavgen.mavgen(opts, [str(tmpdir / xml_path.name)])
        if ok is False or not out.exists():
            raise RuntimeError(f"mavgen failed on {xml_path}")
        return out.read_text(encoding="utf-8")


def regenerate(path: str | os.PathLike = BINDING_PATH) -> pathlib.Path:
    """Write the generated binding to ``path`` (default: the committed module)."""
    path = pathlib.Path(path)
    src = generate_source()
    tmp = path.with_suffix(".py.tmp")
    tmp.write_text(src, encoding="utf-8")
    os.replace(tmp, path)
    return path


def is_current(path: str | os.PathLike = BINDING_PATH) -> bool:
    """True if the committed binding equals what the generator produces now."""
    path = pathlib.Path(path)
    return path.exists() and path.read_text(encoding="utf-8") == generate_source()


_loaded = None


def load():
    """The generated binding module, with the fast CRC and decoder installed (idempotent)."""
    global _loaded
    if _loaded is None:
        from . import adrc_sitl as mod
        if getattr(mod, "mcrf4xx", None) is None:
            mod.mcrf4xx = mcrf4xx
            mod.x25crc = mod._x25crc_fast
        if not hasattr(mod.MAVLink, "decode_generated"):
            mod.MAVLink.decode_generated = mod.MAVLink.decode
            mod.MAVLink.decode = _make_fast_decode(mod)
        if not hasattr(mod.MAVLink_message, "_pack_generated"):
            mod.MAVLink_message._pack_generated = mod.MAVLink_message._pack
            mod.MAVLink_message._pack = _make_fast_pack(mod)
        _loaded = mod
    return _loaded


def _make_fast_decode(mod):
    """``MAVLink.decode`` with the per-message field layout computed once instead of per call.

    Same results as the generated decoder (checked by the tests); frames that
    need what only the generated code does (signing configured, MAV_IGNORE_CRC,
    anything malformed) are handed to it unchanged.
    """
    plans: dict = {}
    header_cls = mod.MAVLink_header
    mapping = mod.mavlink_map
    unknown = mod.MAVLink_unknown
    crc_fn = mod.mcrf4xx if getattr(mod, "mcrf4xx", None) is not None else mcrf4xx

    def plan_for(cls):
        """The class's unpacker and a builder compiled once: ``build(t)`` makes the message from the unpacked
        tuple as the generated decoder does (fields in declaration order, arrays as lists, strings cut at
        the first trailing NUL run), in one call instead of a loop over the fields."""
        order_map, len_map = cls.orders, cls.lengths
        if sum(len_map) == len(len_map):
            items = [(o, 1) for o in order_map]
        else:
            items = [(sum(len_map[:o]), len_map[o]) for o in order_map]
        zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
        parts = []
        for a, k in items:
            if isinstance(zero[a], bytes):
                parts.append(f"t[{a}].rstrip(NUL)")
            elif k == 1:
                parts.append(f"t[{a}]")
            else:
                parts.append(f"list(t[{a}:{a + k}])")
        scope = {"cls": cls, "NUL": b"\x00"}
        exec(f"def build(t):\n    return cls({', '.join(parts)})\n", scope)   # noqa: S102 - indices only
        plan = (cls, cls.unpacker, cls.unpacker.size, cls.crc_extra, scope["build"])
        plans[cls.id] = plan
        return plan

    def decode(self, msgbuf, crc_checked: bool = False):
        """``crc_checked``: the caller (the inbound gate) has verified the checksum already.  A signed frame is
        parsed as the generated code parses it without a key (the gate checks signatures itself)."""
        n = len(msgbuf)
        if (self.signing.secret_key is not None or mod.MAVLINK_IGNORE_CRC or n < 12
                or msgbuf[0] != MARKER_V2):
            return self.decode_generated(msgbuf)
        _, mlen, iflags, cflags, seq, src, comp, lo, hi = _HDR2.unpack_from(msgbuf, 0)
        msgid = lo | (hi << 16)
        tail = 2 + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
        if mlen != n - 10 - tail:
            return self.decode_generated(msgbuf)
        plan = plans.get(msgid)
        if plan is None:
            cls = mapping.get(msgid)
            if cls is None:
                return unknown(msgid, msgbuf)
            plan = plan_for(cls)
        cls, unpacker, csize, crc_extra, build = plan
        crc = msgbuf[n - tail] | (msgbuf[n - tail + 1] << 8)
        if not crc_checked and crc_fn(bytes(msgbuf[1:n - tail]) + bytes((crc_extra,))) != crc:
            return self.decode_generated(msgbuf)   # raises the generated error
        try:
            if mlen >= csize:     # the fields the binding knows (a longer payload carries extensions it does not)
                t = unpacker.unpack_from(msgbuf, 10)
            else:                 # trailing zeros cut by the sender
                t = unpacker.unpack(bytes(msgbuf[10:n - tail]) + bytes(csize - mlen))
        except struct.error:
            return self.decode_generated(msgbuf)
        try:
            m = build(t)
        except Exception:
            return self.decode_generated(msgbuf)
        if tail > 2:
            self.signing.sig_count += 1
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:n - tail]
        m._crc = crc
        m._header = header_cls(msgid, iflags, cflags, mlen, seq, src, comp)
        return m

    return decode


_SIG_STAMP = struct.Struct("<BQ")
_CRC16 = struct.Struct("<H")


def frame_v2(mav, msgid: int, crc_extra: int, payload: bytes) -> tuple[bytes, bytes, int, int]:
    """The MAVLink 2 frame of ``payload`` from link ``mav`` (a pymavlink ``MAVLink``: its sequence number, ids
    and signing): (frame, payload with its trailing zeros cut, incompat flags, checksum).  Signing advances
    the link's signing timestamp by one, as the generated code does; the sequence number is the caller's."""
    body = payload.rstrip(b"\x00") or payload[:1]      # MAVLink 2 cuts trailing zeros, keeps one byte
    signing = mav.signing
    signed = signing.sign_outgoing
    flags = IFLAG_SIGNED if signed else 0
    frame = _HDR2.pack(MARKER_V2, len(body), flags, 0, mav.seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF,
                       msgid >> 16) + body
    crc = mcrf4xx(frame[1:] + bytes((crc_extra,)))
    frame += _CRC16.pack(crc)
    if signed:
        ts = signing.timestamp
        frame += _SIG_STAMP.pack(signing.link_id, ts)[:7]
        frame += hashlib.sha256(bytes(signing.secret_key) + frame).digest()[:6]
        signing.timestamp = ts + 1
    return frame, body, flags, crc


def frame_packer(cls):
    """``pack(mav, *values) -> bytes``: the frame of message class ``cls`` straight from its payload values in
    wire order (``cls.ordered_fieldnames``, arrays flattened), with no message object: the frame
    ``cls(...).pack(mav)`` gives (``tests/test_codec.py``).  For the messages of every control period."""
    payload = cls.unpacker.pack
    msgid, crc_extra = cls.id, cls.crc_extra

    def pack(mav, *values) -> bytes:
        return frame_v2(mav, msgid, crc_extra, payload(*values))[0]

    return pack


def send_frame(mav, frame: bytes) -> None:
    """Send a packed frame on ``mav``'s file as ``MAVLink.send`` sends a message (sequence number, counters, the
    send callback with the frame)."""
    mav.file.write(frame)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(frame)
    if mav.send_callback is not None:
        mav.send_callback(frame, *mav.send_callback_args, **mav.send_callback_kwargs)


def _make_fast_pack(mod):
    """``MAVLink_message._pack`` by :func:`frame_v2`: the generated frame byte for byte, the same state left on
    the message (``_header``, ``_payload``, ``_crc``, ``_msgbuf``) and on the link (the signing timestamp)."""
    header_cls = mod.MAVLink_header
    v2 = float(mod.WIRE_PROTOCOL_VERSION) == 2.0

    def _pack(self, mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
        if force_mavlink1 or not v2:
            return self._pack_generated(mav, crc_extra, payload, force_mavlink1)
        msgid = self._header.msgId
        frame, body, flags, crc = frame_v2(mav, msgid, crc_extra, payload)
        self._payload = body
        self._header = header_cls(msgid, flags, 0, len(body), mav.seq, mav.srcSystem, mav.srcComponent)
        self._crc = crc
        self._msgbuf = bytearray(frame)
        return frame

    return _pack


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mavlink_defs.dialect",
                                 description="regenerate the adrc_sitl MAVLink binding with pymavlink's mavgen")
    ap.add_argument("--check", action="store_true", help="only check that the committed binding is current")
    ap.add_argument("--output", default=str(BINDING_PATH), help="where to write the binding")
    a = ap.parse_args(argv)
    if a.check:
        ok = is_current(a.output)
        print(f"{a.output}: {'current' if ok else 'STALE: run python -m mavlink_defs.dialect'}")
        return 0 if ok else 1
    print(f"wrote {regenerate(a.output)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
