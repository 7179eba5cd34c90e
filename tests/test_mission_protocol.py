"""The mission protocol (sim_bridge.vehicle.mission_protocol) against the MAVLink mission microservice and PX4.

Pure: every inbound message is packed by a MAVLink encoder with the partner's system and component
ids and decoded again, as the link hands it over, so ``get_srcSystem()`` is the sender; the clock
is passed explicitly.
"""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as C

from mavlink_defs import dialect
from sim_bridge.vehicle.mission_protocol import (FENCE, MAX_ITEMS, MISSION, RALLY, RETRY_S, TIMEOUT_S, Item,
                                                 MissionManager)

mod = dialect.load()

VEHICLE = (1, 1)
GCS = (255, 190)          # QGroundControl's ids
OTHER = (245, 1)          # a second ground station
ALL = C.MAV_MISSION_TYPE_ALL
HOME_LAT, HOME_LON = 47.397742, 8.545594
REL_INT, REL = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT
NAN = float("nan")


def wire(msg, src=GCS):
    """``msg`` as the vehicle receives it from ``src``: packed with the sender's ids and decoded."""
    enc = mod.MAVLink(None, src[0], src[1])
    dec = mod.MAVLink(None)
    out = dec.decode(bytearray(msg.pack(enc)))
    assert out is not None and (out.get_srcSystem(), out.get_srcComponent()) == src
    return out


def manager():
    return MissionManager(mod, *VEHICLE)


def e7(deg: float) -> int:
    return int(round(deg * 1e7))


def item_int(seq, command=C.MAV_CMD_NAV_WAYPOINT, frame=REL_INT, lat=None, lon=None, z=10.0, p1=0.0, p2=0.0,
             p3=0.0, p4=NAN, current=0, mission_type=MISSION):
    lat = HOME_LAT + 1e-4 * (seq + 1) if lat is None else lat
    lon = HOME_LON if lon is None else lon
    x, y = (e7(lat), e7(lon)) if frame in (REL_INT, C.MAV_FRAME_GLOBAL_INT) else (0, 0)
    return mod.MAVLink_mission_item_int_message(*VEHICLE, seq, frame, command, current, 1, p1, p2, p3, p4, x, y, z,
                                                mission_type)


def item_float(seq, command=C.MAV_CMD_NAV_WAYPOINT, frame=REL, lat=None, lon=None, z=10.0, p1=0.0, p2=0.0,
               p4=NAN, current=0, mission_type=MISSION):
    lat = HOME_LAT + 1e-4 * (seq + 1) if lat is None else lat
    lon = HOME_LON if lon is None else lon
    return mod.MAVLink_mission_item_message(*VEHICLE, seq, frame, command, current, 1, p1, p2, 0.0, p4, lat, lon, z,
                                            mission_type)


def count(n, mission_type=MISSION):
    return mod.MAVLink_mission_count_message(*VEHICLE, n, mission_type)


def fence_vertex(seq, n=3):
    lat, lon = HOME_LAT + 1e-3 * math.cos(2 * math.pi * seq / n), HOME_LON + 1e-3 * math.sin(2 * math.pi * seq / n)
    return item_int(seq, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, C.MAV_FRAME_GLOBAL_INT, lat, lon, 0.0,
                    p1=float(n), p4=0.0, mission_type=FENCE)


def rally_point(seq):
    return item_int(seq, C.MAV_CMD_NAV_RALLY_POINT, REL_INT, HOME_LAT - 1e-4 * (seq + 1), HOME_LON, 15.0, p4=0.0,
                    mission_type=RALLY)


def addressed_to(msg, dst):
    return (msg.target_system, msg.target_component) == dst


def only(out, name):
    assert len(out) == 1 and out[0].get_type() == name, out
    return out[0]


def expect_request(out, seq, dst=GCS, mission_type=MISSION):
    req = only(out, "MISSION_REQUEST_INT")
    assert req.seq == seq and req.mission_type == mission_type
    assert addressed_to(req, dst)
    return req


def expect_ack(out, result, dst=GCS, mission_type=MISSION):
    ack = only(out, "MISSION_ACK")
    assert ack.type == result, (ack.type, result)
    assert ack.mission_type == mission_type
    assert addressed_to(ack, dst)
    return ack


def upload(mm, items, src=GCS, mission_type=MISSION, now=0.0):
    """A whole upload; the answer to the last item (the MISSION_ACK)."""
    expect_request(mm.handle(wire(count(len(items), mission_type), src), now), 0, src, mission_type)
    out = []
    for i, it in enumerate(items):
        out = mm.handle(wire(it, src), now)
        if i + 1 < len(items):
            expect_request(out, i + 1, src, mission_type)
    return out


# ---------------------------------------------------------------------------------------------- upload
def test_upload_of_three_int_items_requests_each_then_accepts():
    mm = manager()
    items = [item_int(0, z=5.0, p1=2.0, p2=0.5, p4=90.0), item_int(1, z=7.5), item_int(2, z=10.0)]
    assert mm.version == 0 and mm.mission == ()
    out = mm.handle(wire(count(3)), 1.0)
    expect_request(out, 0)
    assert mm.mission == ()           # nothing replaced before the last item is in
    expect_request(mm.handle(wire(items[0]), 1.1), 1)
    expect_request(mm.handle(wire(items[1]), 1.2), 2)
    assert mm.mission == ()
    expect_ack(mm.handle(wire(items[2]), 1.3), C.MAV_MISSION_ACCEPTED)
    assert mm.upload is None
    assert mm.version == 1
    assert mm.current == 0
    assert len(mm.mission) == 3
    first = mm.mission[0]
    assert isinstance(first, Item)
    assert (first.seq, first.frame, first.command) == (0, REL_INT, C.MAV_CMD_NAV_WAYPOINT)
    assert (first.x, first.y) == (e7(HOME_LAT + 1e-4), e7(HOME_LON))
    assert first.lat == pytest.approx(HOME_LAT + 1e-4, abs=1e-7)
    assert (first.z, first.param1, first.param2, first.param4) == (5.0, 2.0, 0.5, 90.0)
    assert first.relative_alt and first.has_position
    assert [it.seq for it in mm.mission] == [0, 1, 2]
    assert [it.z for it in mm.mission] == [5.0, 7.5, 10.0]


def test_a_new_upload_bumps_the_version_and_resets_the_current_item():
    mm = manager()
    expect_ack(upload(mm, [item_int(i) for i in range(3)]), C.MAV_MISSION_ACCEPTED)
    assert mm.set_current(2) and mm.current == 2
    expect_ack(upload(mm, [item_int(i) for i in range(2)]), C.MAV_MISSION_ACCEPTED)
    assert mm.version == 2
    assert mm.current == 0
    assert len(mm.mission) == 2


def test_an_item_marked_current_becomes_the_current_item():
    mm = manager()
    expect_ack(upload(mm, [item_int(0), item_int(1, current=1), item_int(2)]), C.MAV_MISSION_ACCEPTED)
    assert mm.current == 1


def test_upload_with_float_mission_items():
    mm = manager()
    lat1, lon1 = HOME_LAT + 2e-4, HOME_LON - 3e-4
    items = [item_float(0, z=4.0), item_float(1, lat=lat1, lon=lon1, z=6.0, p1=1.5),
             item_float(2, C.MAV_CMD_NAV_LAND, lat=lat1, lon=lon1, z=0.0)]
    out = mm.handle(wire(count(3)), 0.0)
    assert only(out, out[0].get_type()).get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
    for i, it in enumerate(items):
        out = mm.handle(wire(it), 0.1 * (i + 1))
        if i < 2:
            req = out[0]
            assert len(out) == 1 and req.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
            assert req.seq == i + 1 and addressed_to(req, GCS)
    expect_ack(out, C.MAV_MISSION_ACCEPTED)
    assert mm.version == 1 and len(mm.mission) == 3
    wp = mm.mission[1]
    # Float degrees on the wire (float32), stored as degrees * 1e7.
    assert wp.lat == pytest.approx(lat1, abs=1e-5) and wp.lon == pytest.approx(lon1, abs=1e-5)
    assert abs(wp.x - e7(lat1)) < 100 and abs(wp.y - e7(lon1)) < 100
    assert wp.relative_alt and wp.has_position
    assert (wp.z, wp.param1) == (6.0, 1.5)
    assert mm.mission[2].command == C.MAV_CMD_NAV_LAND


def test_a_repeated_earlier_item_re_requests_the_awaited_one():
    mm = manager()
    expect_request(mm.handle(wire(count(3)), 0.0), 0)
    expect_request(mm.handle(wire(item_int(0)), 0.1), 1)
    expect_request(mm.handle(wire(item_int(1)), 0.2), 2)
    # The ground station's retry of item 1 crossed our request for 2; item 0 again, too.
    expect_request(mm.handle(wire(item_int(1, z=99.0)), 0.3), 2)
    expect_request(mm.handle(wire(item_int(0, z=99.0)), 0.35), 2)
    assert mm.mission == ()
    expect_ack(mm.handle(wire(item_int(2)), 0.4), C.MAV_MISSION_ACCEPTED)
    assert [it.z for it in mm.mission] == [10.0, 10.0, 10.0]     # the repeats were dropped
    assert mm.version == 1


BAD_ITEMS = [
    pytest.param(dict(frame=C.MAV_FRAME_LOCAL_NED), C.MAV_MISSION_UNSUPPORTED_FRAME, id="local-frame"),
    pytest.param(dict(frame=C.MAV_FRAME_BODY_FRD), C.MAV_MISSION_UNSUPPORTED_FRAME, id="body-frame"),
    pytest.param(dict(command=C.MAV_CMD_COMPONENT_ARM_DISARM), C.MAV_MISSION_UNSUPPORTED, id="not-a-mission-command"),
    pytest.param(dict(command=C.MAV_CMD_NAV_RALLY_POINT), C.MAV_MISSION_UNSUPPORTED, id="rally-point-in-a-mission"),
    pytest.param(dict(p1=-1.0), C.MAV_MISSION_INVALID_PARAM1, id="negative-hold"),
    pytest.param(dict(z=NAN), C.MAV_MISSION_INVALID_PARAM7, id="altitude-nan"),
]


@pytest.mark.parametrize("bad, result", BAD_ITEMS)
def test_a_bad_item_ends_the_upload_with_its_result_and_keeps_the_old_list(bad, result):
    mm = manager()
    expect_ack(upload(mm, [item_int(0), item_int(1)]), C.MAV_MISSION_ACCEPTED)
    old, version = mm.mission, mm.version
    expect_request(mm.handle(wire(count(3)), 1.0), 0)
    expect_request(mm.handle(wire(item_int(0, z=20.0)), 1.1), 1)
    expect_ack(mm.handle(wire(item_int(1, **bad)), 1.2), result)
    assert mm.upload is None
    assert mm.mission == old and mm.version == version
    assert mm.notices                                     # said in a STATUSTEXT
    # The transfer is over: the rest of it is not taken, and nothing is re-requested.
    assert mm.handle(wire(item_int(2)), 1.3) == []
    assert mm.tick(1.2 + 2 * RETRY_S) == []
    assert mm.mission == old


def test_an_upload_of_count_zero_clears_the_mission():
    mm = manager()
    expect_ack(upload(mm, [item_int(0), item_int(1)]), C.MAV_MISSION_ACCEPTED)
    assert mm.valid()
    assert mm.set_current(1)
    expect_ack(mm.handle(wire(count(0)), 5.0), C.MAV_MISSION_ACCEPTED)
    assert mm.mission == ()
    assert mm.upload is None
    assert mm.version == 2
    assert mm.current == 0
    assert not mm.valid()


def test_another_partners_count_during_an_upload_is_denied_and_the_upload_goes_on():
    mm = manager()
    expect_request(mm.handle(wire(count(2)), 0.0), 0)
    expect_request(mm.handle(wire(item_int(0)), 0.1), 1)
    expect_ack(mm.handle(wire(count(5), OTHER), 0.2), C.MAV_MISSION_DENIED, dst=OTHER)
    expect_ack(mm.handle(wire(count(0), OTHER), 0.25), C.MAV_MISSION_DENIED, dst=OTHER)
    # The other partner's items are not part of this transfer.
    assert mm.handle(wire(item_int(1, z=50.0), OTHER), 0.3) == []
    assert mm.upload is not None and mm.upload.partner == GCS
    expect_ack(mm.handle(wire(item_int(1)), 0.4), C.MAV_MISSION_ACCEPTED)
    assert [it.z for it in mm.mission] == [10.0, 10.0]
    # Once it is over, the other partner may upload.
    expect_ack(upload(mm, [item_int(0, z=3.0)], src=OTHER), C.MAV_MISSION_ACCEPTED, dst=OTHER)
    assert [it.z for it in mm.mission] == [3.0]


def test_the_awaited_item_is_re_requested_after_retry_s_and_the_upload_dropped_after_timeout_s():
    mm = manager()
    t0 = 100.0
    expect_request(mm.handle(wire(count(3)), t0), 0)
    assert mm.tick(t0 + 0.5 * RETRY_S) == []
    expect_request(mm.tick(t0 + RETRY_S + 0.01), 0)
    assert mm.tick(t0 + RETRY_S + 0.02) == []                  # one request per RETRY_S, not per tick
    expect_request(mm.tick(t0 + 2 * RETRY_S + 0.03), 0)
    # Progress: the next item is asked for, and the clocks restart.
    t1 = t0 + 1.0
    expect_request(mm.handle(wire(item_int(0)), t1), 1)
    assert mm.tick(t1 + 0.5 * RETRY_S) == []
    # Silence: re-requested every RETRY_S ...
    retries = []
    t = t1
    step = 0.02
    while t < t1 + TIMEOUT_S - 0.1:
        t += step
        out = mm.tick(t)
        if out:
            expect_request(out, 1)
            retries.append(t)
    assert len(retries) >= int((TIMEOUT_S - 0.2) / (RETRY_S + step)) - 1
    assert all(RETRY_S - 1e-9 <= b - a <= RETRY_S + step + 1e-9 for a, b in zip(retries, retries[1:]))
    assert mm.upload is not None                                # the retries do not count as progress ...
    assert mm.tick(t1 + TIMEOUT_S + 0.01) == []                 # ... and TIMEOUT_S after it, the upload is dropped
    assert mm.upload is None
    assert any("timed out" in n for n in mm.notices)
    assert mm.mission == () and mm.version == 0
    assert mm.tick(t1 + TIMEOUT_S + 1.0) == []
    assert mm.handle(wire(item_int(1)), t1 + TIMEOUT_S + 1.1) == []   # a late item is ignored
    assert mm.mission == ()


def test_an_item_out_of_any_upload_is_ignored():
    mm = manager()
    assert mm.handle(wire(item_int(0)), 0.0) == []
    assert mm.mission == () and mm.upload is None


# -------------------------------------------------------------------------------------------- download
def _stored(mm):
    items = [item_int(0, C.MAV_CMD_NAV_TAKEOFF, z=5.0, p4=0.0),
             item_int(1, z=7.0, p1=3.0, p2=0.4, p4=45.0),
             item_int(2, C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_FRAME_MISSION, z=0.0, p1=1.0, p2=4.0, p4=0.0),
             item_int(3, C.MAV_CMD_NAV_LAND, z=0.0, p4=0.0)]
    expect_ack(upload(mm, items), C.MAV_MISSION_ACCEPTED)
    return items


def test_download_answers_the_count_and_each_request_int_with_the_stored_item():
    mm = manager()
    sent = _stored(mm)
    assert mm.set_current(1)
    c = only(mm.handle(wire(mod.MAVLink_mission_request_list_message(*VEHICLE, MISSION), OTHER), 1.0),
             "MISSION_COUNT")
    assert c.count == 4 and c.mission_type == MISSION and addressed_to(c, OTHER)
    for seq, want in enumerate(sent):
        got = only(mm.handle(wire(mod.MAVLink_mission_request_int_message(*VEHICLE, seq, MISSION), OTHER), 1.1),
                   "MISSION_ITEM_INT")
        assert addressed_to(got, OTHER)
        assert got.seq == seq and got.mission_type == MISSION
        assert (got.frame, got.command, got.x, got.y) == (want.frame, want.command, want.x, want.y)
        # Stored as it came over the wire (float32 params), sent back the same.
        assert (got.z, got.param1, got.param2, got.param3) == pytest.approx(
            (want.z, want.param1, want.param2, want.param3), rel=1e-6)
        assert got.param4 == pytest.approx(want.param4, rel=1e-6)
        assert got.autocontinue == 1
        assert got.current == (1 if seq == 1 else 0)          # the flag is on the current item only


def test_download_answers_mission_request_with_float_mission_items():
    mm = manager()
    sent = _stored(mm)
    got = only(mm.handle(wire(mod.MAVLink_mission_request_message(*VEHICLE, 1, MISSION)), 1.0), "MISSION_ITEM")
    assert addressed_to(got, GCS) and got.seq == 1 and got.current == 0
    assert got.frame == REL                                    # the float variant of the stored _INT frame
    assert got.command == C.MAV_CMD_NAV_WAYPOINT
    assert got.x == pytest.approx(sent[1].x / 1e7, abs=1e-5)
    assert got.y == pytest.approx(sent[1].y / 1e7, abs=1e-5)
    assert (got.z, got.param1) == (7.0, 3.0)
    got0 = only(mm.handle(wire(mod.MAVLink_mission_request_message(*VEHICLE, 0, MISSION)), 1.1), "MISSION_ITEM")
    assert got0.current == 1 and got0.command == C.MAV_CMD_NAV_TAKEOFF
    speed = only(mm.handle(wire(mod.MAVLink_mission_request_message(*VEHICLE, 2, MISSION)), 1.2), "MISSION_ITEM")
    assert speed.frame == C.MAV_FRAME_MISSION and speed.param2 == 4.0


@pytest.mark.parametrize("request_type", ["MISSION_REQUEST_INT", "MISSION_REQUEST"])
def test_a_request_out_of_range_gets_invalid_sequence(request_type):
    mm = manager()
    _stored(mm)
    make = getattr(mod, f"MAVLink_{request_type.lower()}_message")
    for seq, mtype in ((4, MISSION), (65535, MISSION), (0, RALLY), (0, FENCE)):
        expect_ack(mm.handle(wire(make(*VEHICLE, seq, mtype), OTHER), 2.0), C.MAV_MISSION_INVALID_SEQUENCE,
                   dst=OTHER, mission_type=mtype)


def test_an_empty_list_downloads_as_count_zero():
    mm = manager()
    for mtype in (MISSION, FENCE, RALLY):
        c = only(mm.handle(wire(mod.MAVLink_mission_request_list_message(*VEHICLE, mtype)), 0.0), "MISSION_COUNT")
        assert c.count == 0 and c.mission_type == mtype and addressed_to(c, GCS)


# ------------------------------------------------------------------------------------ fence and rally
def test_fence_and_rally_lists_are_stored_apart_and_served_back():
    mm = manager()
    mission = _stored(mm)
    version = mm.version
    expect_ack(upload(mm, [fence_vertex(i) for i in range(3)], mission_type=FENCE), C.MAV_MISSION_ACCEPTED,
               mission_type=FENCE)
    expect_ack(upload(mm, [rally_point(i) for i in range(2)], mission_type=RALLY), C.MAV_MISSION_ACCEPTED,
               mission_type=RALLY)
    assert len(mm.lists[FENCE]) == 3 and len(mm.lists[RALLY]) == 2
    assert [it.command for it in mm.mission] == [it.command for it in mission]      # the mission untouched
    assert mm.version == version                                                     # the navigator does not restart
    assert all(it.mission_type == FENCE for it in mm.lists[FENCE])
    assert all(it.mission_type == RALLY for it in mm.lists[RALLY])
    for mtype, n, cmd in ((FENCE, 3, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION), (RALLY, 2, C.MAV_CMD_NAV_RALLY_POINT)):
        c = only(mm.handle(wire(mod.MAVLink_mission_request_list_message(*VEHICLE, mtype), OTHER), 1.0),
                 "MISSION_COUNT")
        assert (c.count, c.mission_type) == (n, mtype) and addressed_to(c, OTHER)
        for seq in range(n):
            got = only(mm.handle(wire(mod.MAVLink_mission_request_int_message(*VEHICLE, seq, mtype), OTHER), 1.1),
                       "MISSION_ITEM_INT")
            stored = mm.lists[mtype][seq]
            assert got.mission_type == mtype and got.seq == seq and got.command == cmd and addressed_to(got, OTHER)
            assert (got.x, got.y, got.z, got.param1) == (stored.x, stored.y, stored.z, stored.param1)
            assert got.current == 0
    fence0 = only(mm.handle(wire(mod.MAVLink_mission_request_int_message(*VEHICLE, 0, FENCE)), 1.2),
                  "MISSION_ITEM_INT")
    assert fence0.param1 == 3.0                               # the vertex count
    # The mission list is still served as before.
    assert only(mm.handle(wire(mod.MAVLink_mission_request_list_message(*VEHICLE, MISSION)), 1.3),
                "MISSION_COUNT").count == len(mission)


@pytest.mark.parametrize("mtype, bad", [
    (FENCE, lambda: item_int(0, mission_type=FENCE)),                                   # a waypoint in a fence
    (FENCE, lambda: item_int(0, C.MAV_CMD_NAV_RALLY_POINT, mission_type=FENCE)),
    (RALLY, lambda: item_int(0, mission_type=RALLY)),
    (RALLY, lambda: item_int(0, C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, p1=50.0, mission_type=RALLY)),
])
def test_fence_and_rally_lists_take_only_their_own_commands(mtype, bad):
    mm = manager()
    expect_ack(upload(mm, [fence_vertex(i) for i in range(3)], mission_type=FENCE), C.MAV_MISSION_ACCEPTED,
               mission_type=FENCE)
    expect_ack(upload(mm, [rally_point(0)], mission_type=RALLY), C.MAV_MISSION_ACCEPTED, mission_type=RALLY)
    before = dict(mm.lists)
    expect_request(mm.handle(wire(count(1, mtype)), 1.0), 0, mission_type=mtype)
    expect_ack(mm.handle(wire(bad()), 1.1), C.MAV_MISSION_UNSUPPORTED, mission_type=mtype)
    assert mm.lists == before and mm.upload is None


def test_clear_all_with_type_all_clears_every_list():
    mm = manager()
    _stored(mm)
    upload(mm, [fence_vertex(i) for i in range(3)], mission_type=FENCE)
    upload(mm, [rally_point(0)], mission_type=RALLY)
    assert mm.set_current(2)
    version = mm.version
    out = mm.handle(wire(mod.MAVLink_mission_clear_all_message(*VEHICLE, ALL), OTHER), 3.0)
    ack = only(out, "MISSION_ACK")
    assert ack.type == C.MAV_MISSION_ACCEPTED and addressed_to(ack, OTHER) and ack.mission_type == ALL
    assert mm.lists == {MISSION: (), FENCE: (), RALLY: ()}
    assert mm.version == version + 1 and mm.current == 0
    assert not mm.valid()


def test_clear_all_of_one_type_clears_only_that_list():
    mm = manager()
    _stored(mm)
    upload(mm, [fence_vertex(i) for i in range(3)], mission_type=FENCE)
    upload(mm, [rally_point(0)], mission_type=RALLY)
    version = mm.version
    expect_ack(mm.handle(wire(mod.MAVLink_mission_clear_all_message(*VEHICLE, FENCE)), 3.0), C.MAV_MISSION_ACCEPTED,
               mission_type=FENCE)
    assert mm.lists[FENCE] == () and len(mm.lists[RALLY]) == 1 and len(mm.mission) == 4
    assert mm.version == version
    expect_ack(mm.handle(wire(mod.MAVLink_mission_clear_all_message(*VEHICLE, MISSION)), 3.1), C.MAV_MISSION_ACCEPTED)
    assert mm.mission == () and len(mm.lists[RALLY]) == 1
    assert mm.version == version + 1


# ---------------------------------------------------------------------------------------- set current
def test_mission_set_current_in_range_answers_mission_current():
    mm = manager()
    _stored(mm)
    out = mm.handle(wire(mod.MAVLink_mission_set_current_message(*VEHICLE, 2)), 1.0)
    cur = only(out, "MISSION_CURRENT")
    assert cur.seq == 2 and cur.total == 4
    assert mm.current == 2
    assert mm.set_current(3) and mm.current == 3
    assert mm.current_message(C.MISSION_STATE_ACTIVE).seq == 3
    assert mm.current_message(C.MISSION_STATE_ACTIVE).mission_state == C.MISSION_STATE_ACTIVE


def test_mission_set_current_out_of_range_is_refused_with_a_notice():
    mm = manager()
    _stored(mm)
    assert mm.set_current(1)
    assert mm.handle(wire(mod.MAVLink_mission_set_current_message(*VEHICLE, 4)), 1.0) == []
    assert mm.current == 1
    assert mm.notices and "4" in mm.notices[-1]
    assert not mm.set_current(-1) and not mm.set_current(4) and mm.current == 1
    empty = manager()
    assert empty.handle(wire(mod.MAVLink_mission_set_current_message(*VEHICLE, 0)), 1.0) == []
    assert empty.current == 0


# ---------------------------------------------------------------------------------------------- valid
def test_valid_needs_a_navigation_item_in_the_mission():
    mm = manager()
    assert not mm.valid()
    upload(mm, [fence_vertex(i) for i in range(3)], mission_type=FENCE)
    upload(mm, [rally_point(0)], mission_type=RALLY)
    assert not mm.valid()                                     # fences and rally points are no mission
    expect_ack(upload(mm, [item_int(0, C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_FRAME_MISSION, p2=3.0)]),
               C.MAV_MISSION_ACCEPTED)
    assert not mm.valid()                                     # nothing to fly
    expect_ack(upload(mm, [item_int(0, C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_FRAME_MISSION, p2=3.0), item_int(1)]),
               C.MAV_MISSION_ACCEPTED)
    assert mm.valid()
    expect_ack(upload(mm, [item_int(0, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_FRAME_MISSION, z=0.0)]),
               C.MAV_MISSION_ACCEPTED)
    assert mm.valid()


# ---------------------------------------------------------------------------------------------- space
def test_more_than_max_items_gets_no_space_and_keeps_the_list():
    mm = manager()
    _stored(mm)
    old, version = mm.mission, mm.version
    for mtype in (MISSION, FENCE, RALLY):
        expect_ack(mm.handle(wire(count(MAX_ITEMS + 1, mtype)), 1.0), C.MAV_MISSION_NO_SPACE, mission_type=mtype)
        assert mm.upload is None
    assert mm.mission == old and mm.version == version
    expect_request(mm.handle(wire(count(MAX_ITEMS)), 2.0), 0)    # MAX_ITEMS itself fits
    assert mm.upload is not None and mm.upload.count == MAX_ITEMS


# ------------------------------------------------------------------------------ lossy links, cancels
def test_a_later_item_out_of_sequence_re_requests_the_awaited_one():
    # mavlink.io mission service: "If an item is received out-of-sequence the expected item should be
    # re-requested by the vehicle (the out-of-sequence item is dropped)."
    mm = manager()
    expect_request(mm.handle(wire(count(3)), 0.0), 0)
    expect_request(mm.handle(wire(item_int(0)), 0.1), 1)
    expect_request(mm.handle(wire(item_int(2)), 0.2), 1)
    assert mm.mission == () and len(mm.upload.items) == 1


def test_the_last_item_again_after_the_ack_is_acknowledged_again():
    # The ground station's copy of our MISSION_ACK was lost: it sends the last item again.  PX4
    # (handle_mission_item_both, state IDLE with _transfer_seq == seq + 1) answers MISSION_ACK ACCEPTED
    # again, so the upload completes on the ground station's side too.
    mm = manager()
    expect_ack(upload(mm, [item_int(0), item_int(1), item_int(2)]), C.MAV_MISSION_ACCEPTED)
    version = mm.version
    expect_ack(mm.handle(wire(item_int(2)), 1.0), C.MAV_MISSION_ACCEPTED)
    assert mm.version == version and len(mm.mission) == 3


def test_the_partner_cancelling_ends_the_upload():
    # mavlink.io "Canceling Operations": a MISSION_ACK MAV_MISSION_OPERATION_CANCELLED in answer to a
    # request returns both ends to idle (PX4: handle_mission_ack in GETLIST); no more requests follow.
    mm = manager()
    _stored(mm)
    old = mm.mission
    expect_request(mm.handle(wire(count(3)), 0.0), 0)
    expect_request(mm.handle(wire(item_int(0)), 0.1), 1)
    cancel = mod.MAVLink_mission_ack_message(*VEHICLE, C.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    assert mm.handle(wire(cancel), 0.2) == []
    assert mm.upload is None
    assert mm.tick(0.2 + 2 * RETRY_S) == []
    assert mm.mission == old
    # Another partner may upload at once (not denied for TIMEOUT_S).
    expect_request(mm.handle(wire(count(1), OTHER), 0.3), 0, dst=OTHER)


def test_mission_current_without_a_mission_says_total_uint16_max():
    # MISSION_CURRENT.total: "0: Not supported, UINT16_MAX if no mission is present on the vehicle"
    # (PX4 send_mission_current: _count > 0 ? _count : UINT16_MAX).
    mm = manager()
    assert mm.current_message(C.MISSION_STATE_NO_MISSION).total == 65535
    _stored(mm)
    assert mm.current_message(C.MISSION_STATE_NOT_STARTED).total == 4
