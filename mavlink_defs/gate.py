"""The single inbound gate: every received datagram passes here before any handler sees it.

Signing, target checks and input validation live in
one place.  :meth:`InboundGate.feed` takes one UDP datagram and returns the
messages that pass; everything else is counted by reason and reported to
``on_reject`` (never raised), so no handler has to trust a field:

=================  ========================================================
reason             what was wrong
=================  ========================================================
``garbage``        bytes that are not a MAVLink frame (counted per run of bytes)
``truncated``      a frame cut short by the end of the datagram
``bad_flags``      a MAVLink 2 frame with unknown incompatibility flags
``bad_crc``        checksum mismatch (with the message's CRC_EXTRA)
``unknown_id``     a message id the dialect does not define (CRC not checkable)
``bad_signature``  a signed frame the signing policy refuses (wrong key, replay, an unknown stream)
``unsigned``       an unsigned frame the signing policy refuses (signing is required)
``malformed``      a payload pymavlink cannot decode
``other_target``   addressed to another system or component
``non_finite``     a NaN or Inf float field (where NaN has no defined meaning)
``invalid``        refused by a message validator (e.g. an unnormalized quaternion)
=================  ========================================================

Validators are per message type, ``fn(msg) -> None | str`` (a reason text);
they run after the generic checks.  The signing policy hook
``signing(frame_bytes, signed) -> bool`` (:class:`mavlink_defs.signing.SignatureCheck`
when a key is given) runs on every frame with a valid checksum; by default every
well-formed frame passes.  Frames it refuses are also counted per message type
(:attr:`InboundGate.refused_unsigned`), with the policy's reason in the detail.
"""
from __future__ import annotations

import functools
import math
import operator
from collections import Counter
from typing import Callable, Iterable

from . import dialect
from .dialect import IFLAG_SIGNED, MARKER_V1, MARKER_V2, SIGNATURE_LEN, mcrf4xx

isfinite, isinf = math.isfinite, math.isinf

__all__ = ["InboundGate", "REASONS", "NAN_ALLOWED"]

REASONS = ("garbage", "truncated", "bad_flags", "bad_crc", "unknown_id", "bad_signature", "unsigned", "malformed",
           "other_target", "non_finite", "invalid")


# Float fields that carry raw bytes, not a float: int32 parameters travel bytewise, so any bit pattern
# (NaN and Inf included) is a valid value there; the parameter handler checks it by the parameter's type.
BYTEWISE = {"PARAM_SET": {"param_value"}, "PARAM_VALUE": {"param_value"}}

# Float fields in which NaN has a defined meaning in MAVLink ("unused", "keep current", "unknown");
# Inf is refused everywhere else.
NAN_ALLOWED = {
    "COMMAND_LONG": {"param1", "param2", "param3", "param4", "param5", "param6", "param7"},
    "COMMAND_INT": {"param1", "param2", "param3", "param4", "z"},
    "SET_ATTITUDE_TARGET": {"body_roll_rate", "body_pitch_rate", "body_yaw_rate"},
    "ODOMETRY": {"pose_covariance", "velocity_covariance"},
    "SET_POSITION_TARGET_LOCAL_NED": {"x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"},
    "HOME_POSITION": {"q", "approach_x", "approach_y", "approach_z"},
    "MISSION_ITEM_INT": {"param1", "param2", "param3", "param4", "z"},
    "MISSION_ITEM": {"param1", "param2", "param3", "param4", "x", "y", "z"},
    "BATTERY_STATUS": set(),
    "ADRC_ESO_STATE": {"disturbance", "external"},       # the dialect's: NaN where the sender knows no mass
}


class InboundGate:
    """Frame, check and decode datagrams for one receiver (system ``system_id``, component ``component_id``).

    ``system_id=None`` accepts any target (a ground-station side gate).
    """

    def __init__(self, system_id: int | None = None, component_id: int | None = None, module=None,
                 on_reject: Callable[[str, str, object], None] | None = None, check_values: bool = True):
        self.mod = module or dialect.load()
        self.check_values = check_values   # False (a log reader): frames and checksums only, any field value
        self.system_id = system_id
        self.component_id = component_id
        self.on_reject = on_reject
        self.signing: Callable[[bytes, bool], bool] | None = None
        self.validators: dict[str, list[Callable]] = {}
        self.rejected: Counter = Counter()
        self.refused_unsigned: Counter = Counter()    # message name -> frames the signing policy refused
        self.accepted = 0
        self._mav = self.mod.MAVLink(None, 0, 0)
        if hasattr(type(self._mav), "decode_generated"):      # the fast decoder of dialect.load()
            self._decode = functools.partial(self._mav.decode, crc_checked=True)
        else:
            self._decode = self._mav.decode
        self._map = self.mod.mavlink_map
        self._info: dict[int, tuple] = {}

    # -- configuration ---------------------------------------------------------------------
    def add_validator(self, msgname: str, fn: Callable) -> None:
        self.validators.setdefault(msgname, []).append(fn)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    # -- the gate --------------------------------------------------------------------------
    def _reject(self, reason: str, detail: str, source) -> None:
        self.rejected[reason] += 1
        if self.on_reject is not None:
            self.on_reject(reason, detail, source)

    def _msg_info(self, msgid: int):
        info = self._info.get(msgid)
        if info is None:
            cls = self._map.get(msgid)
            if cls is None:
                return None
            raw = BYTEWISE.get(cls.msgname, set())
            nan_ok = NAN_ALLOWED.get(cls.msgname, set())
            arrays = {n for n, k in zip(cls.ordered_fieldnames, cls.array_lengths) if k}   # wire order
            floats = tuple(n for n, t in zip(cls.fieldnames, cls.fieldtypes)
                           if t in ("float", "double") and n not in raw)
            # The quick check (:func:`_finite`): the sum of the scalar floats and of each array where NaN means
            # nothing is finite, and the arrays where NaN means "unknown" hold no infinity.
            scalars = operator.attrgetter(*s_) if (s_ := [n for n in floats if n not in arrays]) else None
            strict = tuple(n for n in floats if n in arrays and n not in nan_ok)
            loose = tuple(n for n in floats if n in arrays and n in nan_ok)
            quick = (scalars, len(s_) == 1, strict, loose)
            target = "target_system" in cls.fieldnames
            target_comp = "target_component" in cls.fieldnames
            info = (cls, cls.crc_extra, floats, nan_ok, target, target_comp, quick)
            self._info[msgid] = info
        return info

    def feed(self, data: bytes, source=None) -> list:
        """All messages in datagram ``data`` that pass the gate, in order."""
        out = []
        n = len(data)
        i = 0
        junk = False
        while i < n:
            magic = data[i]
            if magic == MARKER_V2:
                if n - i < 12:
                    self._reject("truncated", f"{n - i} bytes after the MAVLink 2 marker", source)
                    break
                plen, iflags = data[i + 1], data[i + 2]
                total = 12 + plen + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                crc_end = i + 10 + plen
                if iflags & ~IFLAG_SIGNED:
                    self._reject("bad_flags", f"incompat_flags 0x{iflags:02x}", source)
                    i += 1
                    junk = True
                    continue
            elif magic == MARKER_V1:
                if n - i < 8:
                    self._reject("truncated", f"{n - i} bytes after the MAVLink 1 marker", source)
                    break
                plen = data[i + 1]
                total = 8 + plen
                msgid = data[i + 5]
                crc_end = i + 6 + plen
                iflags = 0
            else:
                if not junk:
                    self._reject("garbage", f"byte 0x{magic:02x} where a frame should start", source)
                    junk = True
                i += 1
                continue
            if n - i < total:
                self._reject("truncated", f"frame of {total} bytes, {n - i} left", source)
                break
            info = self._msg_info(msgid)
            if info is None:
                # Without CRC_EXTRA the frame cannot be checked: skip it whole if it looks like one.
                self._reject("unknown_id", f"message id {msgid}", source)
                i += total
                junk = False
                continue
            cls, crc_extra, floats, nan_ok, has_target, has_tcomp, quick = info
            frame = data[i:i + total]
            crc = data[crc_end] | (data[crc_end + 1] << 8)
            if mcrf4xx(data[i + 1:crc_end] + bytes((crc_extra,))) != crc:
                self._reject("bad_crc", f"{cls.msgname}", source)
                i += 1
                junk = True
                continue
            i += total
            junk = False
            signed = bool(iflags & IFLAG_SIGNED)
            if self.signing is not None and not self.signing(frame, signed):
                self.refused_unsigned[cls.msgname] += 1
                why = getattr(self.signing, "why", "")
                self._reject("bad_signature" if signed else "unsigned",
                             f"{cls.msgname} ({why})" if why else cls.msgname, source)
                continue
            try:
                # The checksum was verified above; a decoder that can skip it is told so.
                msg = self._decode(bytearray(frame))
            except Exception as exc:  # pymavlink raises MAVError and struct errors
                self._reject("malformed", f"{cls.msgname}: {exc}", source)
                continue
            if self.system_id is not None and has_target:
                ts = msg.target_system
                if ts != 0 and ts != self.system_id:
                    self._reject("other_target", f"{cls.msgname} for system {ts}", source)
                    continue
                if has_tcomp and self.component_id is not None:
                    tc = msg.target_component
                    if tc != 0 and tc != self.component_id:
                        self._reject("other_target", f"{cls.msgname} for component {tc}", source)
                        continue
            bad = None if not self.check_values or _finite(msg, quick) else _non_finite(msg, floats, nan_ok)
            if bad:
                self._reject("non_finite", f"{cls.msgname}.{bad}", source)
                continue
            vals = self.validators.get(cls.msgname)
            if vals:
                why = None
                for fn in vals:
                    why = fn(msg)
                    if why:
                        break
                if why:
                    self._reject("invalid", f"{cls.msgname}: {why}", source)
                    continue
            self.accepted += 1
            out.append(msg)
        return out


def _finite(msg, quick) -> bool:
    """True when no float field is NaN or Inf where it must not be (most frames: one sum per group); False
    means "look field by field" (:func:`_non_finite` names the field, or finds that NaN was allowed there)."""
    scalars, single, strict, loose = quick
    if scalars is not None:
        v = scalars(msg)
        # a sum of float32 values cannot overflow a double: it is finite exactly when every term is
        if not isfinite(v if single else sum(v)):
            return False
    for name in strict:
        if not isfinite(sum(getattr(msg, name))):
            return False
    for name in loose:
        if any(map(isinf, getattr(msg, name))):
            return False
    return True


def _non_finite(msg, floats: Iterable[str], nan_ok) -> str | None:
    isfinite, isnan = math.isfinite, math.isnan
    for name in floats:
        v = getattr(msg, name)
        if isinstance(v, (list, tuple)):
            for x in v:
                if not isfinite(x) and not (name in nan_ok and isnan(x)):
                    return name
        elif not isfinite(v) and not (name in nan_ok and isnan(v)):
            return name
    return None


