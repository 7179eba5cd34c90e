"""The hot-path codec (``mavlink_defs.dialect``): frames byte for byte and messages field by field the generated
pymavlink code's, signed and unsigned, on every message the vehicle and the companion send."""
from __future__ import annotations

import math
import random
import types

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.control.params import ControllerParams
from mavlink_defs import dialect
from mavlink_defs.gate import InboundGate
from mavlink_defs.signing import enable_signing
from sim_bridge import telemetry
from sim_bridge.config import load_vehicle_config
from sim_bridge.vehicle import Vehicle

mod = dialect.load()
KEY = bytes(range(32))


def _link(signed: bool, sysid=1, compid=1, seq=0, stamp=None):
    mav = mod.MAVLink(None, sysid, compid)
    mav.seq = seq
    if signed:
        enable_signing(mav, KEY, 2)
        mav.signing.timestamp = stamp
    return mav


def generated_frame(msg, mav) -> bytes:
    """``msg`` packed by the generated ``MAVLink_message._pack``."""
    msg._pack = types.MethodType(mod.MAVLink_message._pack_generated, msg)
    try:
        return bytes(msg.pack(mav))
    finally:
        del msg._pack


def _vehicle_messages() -> list:
    """Every stream and answer the vehicle builds, from a vehicle that has flown a little (noise, set-point)."""
    v = Vehicle(load_vehicle_config("paper"), ControllerParams())
    for _ in range(20):
        v.begin_period()
        v.step()
    msgs = [build(v, mod) for build in telemetry.BUILDERS.values()]
    msgs += [telemetry.autopilot_version(v, mod), telemetry.protocol_version(v, mod),
             mod.MAVLink_statustext_message(4, b"Failsafe activated", 0, 0),
             mod.MAVLink_command_ack_message(511, 0, 0, 0, 245, 191),
             mod.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.5, 9, 31, 4)]
    return msgs


def _companion_messages(rng) -> list:
    q = [rng.uniform(-1, 1) for _ in range(4)]
    return [mod.MAVLink_set_attitude_target_message(rng.randrange(2 ** 32), 1, 1, 7, q, 0.0, 0.0, 0.0,
                                                   rng.uniform(0, 1)),
            mod.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                          mavlink.MAV_STATE_ACTIVE, 3),
            mod.MAVLink_command_long_message(1, 1, 511, 0, 331.0, 5000.0, 0, 0, 0, 0, math.nan),
            mod.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1),
            mod.MAVLink_set_position_target_local_ned_message(7, 1, 1, 1, 0b110111111000, 1.0, -2.0, -3.0,
                                                             0, 0, 0, 0, 0, 0, 0.5, 0.0)]


def _state(m) -> dict:
    """Everything a message object carries: its fields, header, payload, checksum, frame and signing marks."""
    h = m.get_header()
    return {"fields": repr([getattr(m, f) for f in m.get_fieldnames()]), "type": m.get_type(),
            "header": (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent),
            "payload": bytes(m.get_payload()), "crc": m.get_crc(), "msgbuf": bytes(m.get_msgbuf()),
            "signed": m.get_signed(), "link_id": m.get_link_id()}


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("side", ["vehicle", "companion"])
def test_frames_equal_the_generated_packer_byte_for_byte(signed, side):
    rng = random.Random(7)
    msgs = _vehicle_messages() if side == "vehicle" else _companion_messages(rng)
    stamp = 123_456_789_012
    for k, msg in enumerate(msgs):
        seq = (250 + k) % 256                      # across the wrap of the sequence number
        fast_mav, gen_mav = _link(signed, seq=seq, stamp=stamp), _link(signed, seq=seq, stamp=stamp)
        fast = msg.pack(fast_mav)
        fast_state = _state(msg)
        gen = generated_frame(msg, gen_mav)
        assert isinstance(fast, bytes) and fast == gen, msg.get_type()
        assert fast_state == _state(msg), msg.get_type()
        if signed:
            assert fast[2] & mavlink.MAVLINK_IFLAG_SIGNED and fast_mav.signing.timestamp == stamp + 1
        assert fast_mav.signing.timestamp == gen_mav.signing.timestamp


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_messages_equal_the_generated_decoder_field_by_field(signed):
    rng = random.Random(11)
    msgs = _vehicle_messages() + _companion_messages(rng) + _companion_messages(rng)
    fast_rx, gen_rx = mod.MAVLink(None, 245, 191), mod.MAVLink(None, 245, 191)
    for msg in msgs:
        frame = bytes(msg.pack(_link(signed, sysid=3, compid=7, seq=rng.randrange(256), stamp=99)))
        a = fast_rx.decode(bytearray(frame), crc_checked=rng.random() < 0.5)
        b = gen_rx.decode_generated(bytearray(frame))
        assert type(a) is type(b) and _state(a) == _state(b), msg.get_type()
        assert a.get_srcSystem() == 3 and a.get_srcComponent() == 7
    assert fast_rx.signing.sig_count == gen_rx.signing.sig_count == (len(msgs) if signed else 0)


def test_damaged_frames_go_to_the_generated_decoder_and_fail_as_it_does():
    frame = bytearray(_companion_messages(random.Random(1))[0].pack(_link(True, stamp=5)))
    rx = mod.MAVLink(None, 1, 1)
    bad_crc = bytearray(frame)
    bad_crc[-14] ^= 0xFF
    with pytest.raises(mod.MAVError, match="invalid MAVLink CRC"):
        rx.decode(bad_crc)
    with pytest.raises(mod.MAVError, match="length"):
        rx.decode(frame[:-3])


def test_the_gate_passes_what_the_generated_decoder_gives():
    gate = InboundGate(None)
    for signed in (False, True):
        for msg in _vehicle_messages():
            frame = bytes(msg.pack(_link(signed, stamp=77)))
            (got,) = gate.feed(frame)
            assert _state(got) == _state(mod.MAVLink(None, 0, 0).decode_generated(bytearray(frame)))
    assert gate.rejected_total == 0


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_per_period_frames_without_message_objects_equal_the_messages_frames(signed):
    from companion.offboard.step import Setpoint, setpoint_frame

    v = Vehicle(load_vehicle_config("paper"), ControllerParams())
    rng = random.Random(3)
    for k in range(5):
        v.begin_period()
        a, b = _link(signed, seq=k * 60, stamp=10 + k), _link(signed, seq=k * 60, stamp=10 + k)
        assert telemetry.odometry_frame(v, a) == generated_frame(telemetry.odometry(v, mod), b)
        q = [rng.uniform(-1, 1) for _ in range(4)]
        stamp, thrust = rng.randrange(2 ** 32), rng.uniform(0, 1)
        sp = setpoint_frame(a, Setpoint(stamp, tuple(q), thrust), (1, 1))
        msg = mod.MAVLink_set_attitude_target_message(stamp, 1, 1, 7, q, 0.0, 0.0, 0.0, thrust)
        assert sp == generated_frame(msg, b)
        assert a.signing.timestamp == b.signing.timestamp and a.seq == b.seq
        v.step()


def test_send_frame_keeps_the_links_books_as_send_does():
    sent, calls = [], []

    class File:
        def write(self, buf):
            sent.append(bytes(buf))

    a, b = mod.MAVLink(File(), 1, 1), mod.MAVLink(File(), 1, 1)
    a.set_send_callback(calls.append)
    b.set_send_callback(calls.append)
    a.seq = b.seq = 255
    msg = mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    dialect.send_frame(a, bytes(msg.pack(a)))
    b.send(msg)
    assert sent[0] == sent[1] and a.seq == b.seq == 0
    assert (a.total_packets_sent, a.total_bytes_sent) == (b.total_packets_sent, b.total_bytes_sent)
    assert calls[0] == sent[0] and calls[1] is msg      # the callback gets the frame (a tlog writer takes both)


def test_the_framing_constants_written_out_are_mavlinks():
    """The markers, the signed flag and the signature length the framing code uses without importing a binding:
    the values of pymavlink's common dialect and of the project's binding."""
    for binding in (mavlink, mod):
        assert (dialect.MARKER_V1, dialect.MARKER_V2, dialect.IFLAG_SIGNED, dialect.SIGNATURE_LEN) == (
            binding.PROTOCOL_MARKER_V1, binding.PROTOCOL_MARKER_V2, binding.MAVLINK_IFLAG_SIGNED,
            binding.MAVLINK_SIGNATURE_BLOCK_LEN)


def test_the_packages_take_mavlinks_constants_from_the_projects_binding():
    """The binding holds common.xml: every common constant and enum entry is pymavlink's common dialect's, so the
    packages read them there and a process imports one 1.8 MB binding, not two."""
    names = [n for n in dir(mavlink) if n.isupper() and isinstance(getattr(mavlink, n), (int, float, str))
             and n != "DIALECT"]                   # the dialect's own name: "common" there, "adrc_sitl" here
    assert len(names) > 1000
    assert all(getattr(mod, n) == getattr(mavlink, n) for n in names)
    assert all({v: e.name for v, e in mod.enums[k].items()} == {v: e.name for v, e in entries.items()}
               for k, entries in mavlink.enums.items())
