"""The wire contract: dialect XML and its generated binding, fast CRC/decoder, endpoint URLs, the inbound gate."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from mavlink_defs import dialect, frames
from mavlink_defs.connection import EndpointError, connect, parse_url
from mavlink_defs.gate import InboundGate

mod = dialect.load()


def test_committed_binding_is_what_mavgen_generates():
    src = dialect.generate_source()
    assert dialect.BINDING_PATH.read_text(encoding="utf-8") == src
    assert "ADRC_ESO_STATE" in src and "Generated from: ('adrc_sitl.xml,common.xml" in src


def test_regenerate_writes_the_same_file(tmp_path):
    out = dialect.regenerate(tmp_path / "adrc_sitl.py")
    assert out.read_text(encoding="utf-8") == dialect.BINDING_PATH.read_text(encoding="utf-8")
    assert dialect.main(["--check"]) == 0
    assert dialect.main(["--check", "--output", str(tmp_path / "missing.py")]) == 1


def test_dialect_includes_common_and_defines_the_eso_message():
    assert "<include>common.xml</include>" in dialect.XML_PATH.read_text()
    assert mod.MAVLINK_MSG_ID_ADRC_ESO_STATE == 54000
    assert mod.MAVLINK_MSG_ID_HEARTBEAT == 0 and mod.MAVLINK_MSG_ID_ODOMETRY == 331
    # PROTOCOL_VERSION is MAVLink's standard message: same CRC_EXTRA as everywhere else.
    assert mod.MAVLink_protocol_version_message.crc_extra == 217


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
@settings(max_examples=200, deadline=None)
def test_fast_crc_equals_pymavlink_crc(data, seed):
    slow = mod._x25crc_slow()
    slow.crc = seed
    slow.accumulate(data)
    assert dialect.mcrf4xx(data, seed) == dialect.mcrf4xx_binascii(data, seed) == slow.crc


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)


@given(finite, finite, finite, st.lists(finite, min_size=4, max_size=4), st.integers(0, 2 ** 64 - 1),
       st.integers(0, 255))
@settings(max_examples=100, deadline=None)
def test_fast_decoder_matches_generated_decoder(x, y, z, q, t, counter):
    mav = mod.MAVLink(None, 3, 7)
    msgs = [
        mod.MAVLink_odometry_message(t, 1, 12, x, y, z, q, y, z, x, x, y, z, [math.nan] + [x] * 20, [y] * 21,
                                     counter, 8, 100),
        mod.MAVLink_adrc_eso_state_message(t, [x, y, z], q[:3], q[1:], [z, y, x], counter % 3),
        mod.MAVLink_param_value_message(b"ATT_ESO_WO", x, 9, 31, counter),
        mod.MAVLink_statustext_message(4, b"Failsafe", 0, 0),
        mod.MAVLink_set_attitude_target_message(counter, 1, 1, 7, q, 0.0, 0.0, 0.0, x),
    ]
    for m in msgs:
        buf = bytearray(m.pack(mav))
        a = mav.decode(bytearray(buf))
        b = mav.decode_generated(bytearray(buf))
        assert a.get_type() == b.get_type()
        assert a.get_srcSystem() == 3 and a.get_srcComponent() == 7
        for f in a.get_fieldnames():
            assert repr(getattr(a, f)) == repr(getattr(b, f)), f


def test_eso_state_over_udp_with_the_connection_helper():
    rx = connect("udpin:127.0.0.1:0")
    try:
        port = rx.port.getsockname()[1]
        tx = connect(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        try:
            tx.mav.adrc_eso_state_send(123456, [0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [-5.0, 0.0, 5.0], [7.0, 8.0, 9.0], 1)
            m = rx.recv_match(type="ADRC_ESO_STATE", blocking=True, timeout=3)
        finally:
            tx.close()
    finally:
        rx.close()
    assert m is not None and m.time_usec == 123456 and m.controller == 1
    assert m.z3 == [-5.0, 0.0, 5.0] and m.get_srcSystem() == 1


@pytest.mark.parametrize("url, words", [
    ("udp:127.0.0.1:14540", "unknown scheme"), ("udpin:127.0.0.1", "expected udpin:HOST:PORT"),
    ("udpout:127.0.0.1:port", "not an integer"), ("udpout:127.0.0.1:70000", "out of range"),
    ("udpout::14540", "missing HOST"), ("tcp:localhost:5760", "unknown scheme"), ("", "expected"),
])
def test_bad_urls_get_one_clear_line(url, words):
    with pytest.raises(EndpointError) as exc:
        parse_url(url, "--offboard-url")
    text = str(exc.value)
    assert words in text and "--offboard-url" in text and "\n" not in text


def test_good_urls_parse():
    ep = parse_url("udpin:0.0.0.0:14540")
    assert (ep.mode, ep.host, ep.port) == ("udpin", "0.0.0.0", 14540)
    assert str(parse_url("udpout:localhost:14550")) == "udpout:localhost:14550"


# ---------------------------------------------------------------- the inbound gate
def _frame(msg, sysid=255, compid=190):
    return bytes(msg.pack(mod.MAVLink(None, sysid, compid)))


def _sat(target=1, q=(1.0, 0.0, 0.0, 0.0), thrust=0.5):
    return mod.MAVLink_set_attitude_target_message(10, target, 1, 7, list(q), 0.0, 0.0, 0.0, thrust)


def test_gate_accepts_good_frames_and_counts_each_kind_of_bad_one():
    seen = []
    gate = InboundGate(1, 1, on_reject=lambda r, d, s: seen.append(r))
    good = _frame(_sat())
    assert [m.get_type() for m in gate.feed(good)] == ["SET_ATTITUDE_TARGET"]
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (0x10, 0x27, 0x09)   # message id 600080: not in the dialect
    cases = {
        "garbage": b"\x01\x02hello",
        "bad_crc": bytes(bad_crc),
        "unknown_id": bytes(unknown),
        "truncated": good[:20],
        "other_target": _frame(_sat(target=7)),
        "non_finite": _frame(_sat(thrust=math.nan)),
    }
    for reason, data in cases.items():
        assert gate.feed(data) == [], reason
        assert seen[-1] == reason
        assert gate.rejected[reason] == 1
    # A frame after garbage in the same datagram still gets through.
    assert len(gate.feed(b"\x00junk" + good + b"\xff")) == 1
    assert gate.accepted == 2


def test_gate_validators_and_broadcast_targets():
    gate = InboundGate(1, 1)
    gate.add_validator("SET_ATTITUDE_TARGET",
                       lambda m: None if abs(frames.quaternion_norm(m.q) - 1) < 1e-3 else "unnormalized")
    assert gate.feed(_frame(_sat(q=(2.0, 0.0, 0.0, 0.0)))) == []
    assert gate.rejected["invalid"] == 1
    assert len(gate.feed(_frame(_sat(target=0)))) == 1          # broadcast is for everyone
    hb = _frame(mod.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert len(gate.feed(hb)) == 1                               # no target field: accepted
    # NaN means "unused" in COMMAND_LONG params; Inf never passes.
    cmd = mod.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert len(gate.feed(_frame(cmd))) == 1
    cmd.param1 = math.inf
    assert gate.feed(_frame(cmd)) == [] and gate.rejected["non_finite"] == 1


@given(st.binary(max_size=600))
@settings(max_examples=300, deadline=None)
def test_gate_never_raises_on_arbitrary_bytes(data):
    gate = InboundGate(1, 1)
    out = gate.feed(data)
    assert gate.accepted == len(out)


@given(st.binary(min_size=1, max_size=60), st.integers(0, 200))
@settings(max_examples=200, deadline=None)
def test_gate_never_raises_on_corrupted_frames(noise, where):
    good = bytearray(_frame(_sat()))
    i = where % len(good)
    good[i:i + len(noise)] = noise
    InboundGate(1, 1).feed(bytes(good))


# ---------------------------------------------------------------- frames
angle = st.floats(-20, 20, allow_nan=False)


@given(st.tuples(angle, angle, angle), st.tuples(angle, angle, angle), st.booleans())
@settings(max_examples=300, deadline=None)
def test_nearest_euler_is_its_definition_to_the_last_bit(euler, near, close):
    """The written-out nearest_euler against its definition: both candidates wrapped toward ``near`` by
    wrap_near, the nearer kept (the first on a tie)."""
    if close:
        near = tuple(e + d for e, d in zip(euler, (1e-12, math.pi, -2 * math.pi)))
    phi, theta, psi = euler
    cands = [tuple(frames.wrap_near(a, r) for a, r in zip(c, near))
             for c in ((phi, theta, psi), (phi + math.pi, math.pi - theta, psi + math.pi))]
    d = [sum((a - r) ** 2 for a, r in zip(c, near)) for c in cands]
    assert frames.nearest_euler(euler, near) == (cands[1] if d[1] < d[0] else cands[0])


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-6, 6))
@settings(max_examples=200, deadline=None)
def test_nearest_euler_recovers_integrated_angles(phi, theta, psi):
    """Eq. (1) integrates Euler angles; a quaternion stream gives them back with the previous sample as hint."""
    if abs(math.cos(theta)) < 1e-3:
        return  # gimbal lock: roll and yaw are not separable
    q = frames.paper_euler_to_ned_quaternion(phi, theta, psi)
    near = (phi + 0.05, theta - 0.05, psi + 0.05)
    got = frames.ned_quaternion_to_paper_euler(q, near=near)
    assert got == pytest.approx((phi, theta, psi), abs=1e-6)
    # Without a hint the principal angles describe the same rotation.
    back = frames.paper_euler_to_ned_quaternion(*frames.ned_quaternion_to_paper_euler(q))
    assert abs(abs(sum(a * b for a, b in zip(back, q))) - 1) < 1e-9


def test_lockstep_polls_only_while_the_host_has_a_core_to_spare():
    """SpinPolicy: polling allowed while no more tasks are runnable than cores, looked at once a second."""
    from mavlink_defs.connection import SpinPolicy, _runnable_tasks
    clock, runnable = [0.0], [2.0]
    p = SpinPolicy(cores=2, clock=lambda: clock[0], runnable=lambda: runnable[0])
    assert p.allowed()                       # this process and the peer it woke: a core each
    runnable[0] = 3.0                        # a third busy task (another test worker)
    clock[0] = 0.5
    assert p.allowed()                       # not looked at again within the second
    clock[0] = 1.0
    assert not p.allowed()
    runnable[0] = 1.0
    clock[0] = 2.5
    assert p.allowed()
    assert _runnable_tasks() > 0.0           # this process is running as it reads
