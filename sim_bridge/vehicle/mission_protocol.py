"""The MAVLink mission protocol as PX4 serves it: upload, download, clear, set current, for missions, fences, rally.

Follows PX4 ``src/modules/mavlink/mavlink_mission.cpp`` (MavlinkMissionManager) and the MAVLink
mission microservice (mavlink.io/en/services/mission.html), without I/O: :class:`MissionManager`
takes the inbound messages (and the wall clock, for the protocol's retries and timeouts) and
returns the messages to send; the link (:mod:`sim_bridge.server`) sends them to the partner.

* Download: MISSION_REQUEST_LIST -> MISSION_COUNT; each MISSION_REQUEST_INT (or the older
  MISSION_REQUEST) -> MISSION_ITEM_INT (MISSION_ITEM); the partner ends with MISSION_ACK.
* Upload: MISSION_COUNT -> MISSION_REQUEST_INT for item 0, 1, ... (each re-sent after
  ``RETRY_S`` of silence, the transfer dropped after ``TIMEOUT_S``); each item is checked as it
  arrives (frame, command; a bad one ends the transfer with the MISSION_ACK error PX4 gives)
  and the new list replaces the old one only when the last item is in (MISSION_ACK ACCEPTED).
  A count of 0 clears.  One upload at a time: another partner's MISSION_COUNT meanwhile gets
  MAV_MISSION_DENIED; the same partner's restarts the transfer.
* MISSION_CLEAR_ALL (a type, or MAV_MISSION_TYPE_ALL) -> MISSION_ACK; MISSION_SET_CURRENT
  (and MAV_CMD_DO_SET_MISSION_CURRENT, through :meth:`MissionManager.set_current`) ->
  MISSION_CURRENT.

Missions (type 0) take the navigation commands the vehicle flies (:data:`NAV_COMMANDS`, in the
global frames, or MAV_FRAME_MISSION for a return) and DO_CHANGE_SPEED; payload commands (camera,
gimbal) are stored and skipped in flight (the vehicle has no payload).  Fences (type 1) and rally
points (type 2) are stored and served back; the vehicle does not enforce fences.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavlink_defs import adrc_sitl as mavlink

__all__ = ["Item", "MissionManager", "NAV_COMMANDS", "PAYLOAD_COMMANDS", "MAX_ITEMS", "RETRY_S", "TIMEOUT_S",
           "MISSION", "FENCE", "RALLY", "check_item"]

MISSION, FENCE, RALLY = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY)
_ALL = mavlink.MAV_MISSION_TYPE_ALL
MAX_ITEMS = 500          # per type (PX4's dataman holds DM_KEY_WAYPOINTS_OFFBOARD_0_MAX = 500 on SITL)
RETRY_S = 0.25           # s without the requested item before asking again (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT)
TIMEOUT_S = 5.0          # s without progress before a transfer is dropped (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT)

C = mavlink
NAV_COMMANDS = frozenset({C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM,
                          C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF})
DO_COMMANDS = frozenset({C.MAV_CMD_DO_CHANGE_SPEED})
PAYLOAD_COMMANDS = frozenset(getattr(C, n) for n in (
    "MAV_CMD_DO_MOUNT_CONTROL", "MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW", "MAV_CMD_DO_SET_CAM_TRIGG_DIST",
    "MAV_CMD_IMAGE_START_CAPTURE", "MAV_CMD_IMAGE_STOP_CAPTURE", "MAV_CMD_VIDEO_START_CAPTURE",
    "MAV_CMD_VIDEO_STOP_CAPTURE", "MAV_CMD_DO_DIGICAM_CONTROL", "MAV_CMD_DO_SET_ROI_NONE",
    "MAV_CMD_DO_SET_ROI_LOCATION", "MAV_CMD_NAV_DELAY") if hasattr(C, n))
FENCE_COMMANDS = frozenset({C.MAV_CMD_NAV_FENCE_RETURN_POINT, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                            C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                            C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION})
RALLY_COMMANDS = frozenset({C.MAV_CMD_NAV_RALLY_POINT})
GLOBAL_FRAMES = frozenset({C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_INT,
                           C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True, slots=True)
class Item:
    """One stored item, as MISSION_ITEM_INT carries it (x, y: degrees * 1e7 in the global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    @property
    def relative_alt(self) -> bool:
        return self.frame in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

    @property
    def has_position(self) -> bool:
        """A global position is given (0, 0 means "here", as QGC and MAVSDK send it for takeoff and land)."""
        return self.frame in GLOBAL_FRAMES and (self.x != 0 or self.y != 0)


def item_from_message(msg, mission_type: int) -> Item:
    """An :class:`Item` from MISSION_ITEM_INT, or from MISSION_ITEM (float degrees, scaled to 1e7)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        frame = msg.frame
        if frame in GLOBAL_FRAMES:
            x, y = _deg_e7(x), _deg_e7(y)
        else:
            x, y = int(x), int(y)
    return Item(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), int(x), int(y),
                float(msg.z), mission_type)


def _deg_e7(v: float) -> int:
    return int(round(v * 1e7)) if math.isfinite(v) else 0


def check_item(it: Item) -> tuple[int, str] | None:
    """(MAV_MISSION_RESULT, reason) if the item cannot be stored, as PX4's parse_mavlink_mission_item refuses."""
    if it.mission_type == MISSION:
        if it.command in NAV_COMMANDS:
            if it.command == C.MAV_CMD_NAV_RETURN_TO_LAUNCH and it.frame == C.MAV_FRAME_MISSION:
                return None
            if it.frame not in GLOBAL_FRAMES:
                return C.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {it.frame} of a navigation item"
            if not math.isfinite(it.z) and it.command != C.MAV_CMD_NAV_LAND:
                return C.MAV_MISSION_INVALID_PARAM7, "altitude not finite"
            if it.has_position and not (-90e7 <= it.x <= 90e7 and -180e7 <= it.y <= 180e7):
                return C.MAV_MISSION_INVALID_PARAM5_X, "position out of range"
            if it.command in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME) and it.param1 < 0:
                return C.MAV_MISSION_INVALID_PARAM1, "negative hold time"
            return None
        if it.command in DO_COMMANDS or it.command in PAYLOAD_COMMANDS:
            return None
        return C.MAV_MISSION_UNSUPPORTED, f"command {it.command}"
    allowed = FENCE_COMMANDS if it.mission_type == FENCE else RALLY_COMMANDS
    if it.command not in allowed:
        return C.MAV_MISSION_UNSUPPORTED, f"command {it.command} in a type {it.mission_type} list"
    if it.frame not in GLOBAL_FRAMES:
        return C.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {it.frame}"
    return None


@dataclass(slots=True)
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    last_progress: float = 0.0
    last_request: float = 0.0
    int_mode: bool = True        # request with MISSION_REQUEST_INT (False once the partner sends MISSION_ITEM)


class MissionManager:
    """The stored lists (mission, fence, rally), the current mission item and the one upload in progress."""

    def __init__(self, mod, sysid: int, compid: int):
        self.mod = mod
        self.sysid, self.compid = sysid, compid
        self.lists: dict[int, tuple[Item, ...]] = {MISSION: (), FENCE: (), RALLY: ()}
        self.current = 0           # the mission item the vehicle flies (or will fly) next
        self.version = 0           # +1 whenever the mission list changes (the navigator restarts on it)
        self.upload: _Upload | None = None
        self.jumps = 0             # +1 whenever the current item is set from outside (the navigator follows it)
        self._done: tuple | None = None   # (partner, type, count) of the last completed upload
        self.notices: list[str] = []   # STATUSTEXT for the link to send

    # ------------------------------------------------------------------ state
    @property
    def mission(self) -> tuple[Item, ...]:
        return self.lists[MISSION]

    def valid(self) -> bool:
        """A mission the vehicle can fly is stored (PX4: the navigator's mission valid flag)."""
        return any(it.command in NAV_COMMANDS for it in self.mission)

    def set_current(self, seq: int) -> bool:
        """Make item ``seq`` the current one (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT); False if out of range."""
        if not (0 <= seq < len(self.mission)):
            return False
        self.current = int(seq)
        self.jumps += 1
        return True

    def current_message(self, state: int):
        """MISSION_CURRENT for the current item, with the mission's MISSION_STATE ``state``."""
        n = len(self.mission)
        # total: 0 would mean "not supported"; UINT16_MAX is "no mission" (PX4 send_mission_current).
        return self.mod.MAVLink_mission_current_message(min(self.current, max(n - 1, 0)), n or 0xFFFF, state, 0)

    # ------------------------------------------------------------------ inbound
    def handle(self, msg, now: float) -> list:
        """The answers to one mission-protocol message (already checked to be addressed to this vehicle)."""
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", MISSION))
        if name == "MISSION_REQUEST_LIST":
            if mtype not in self.lists:
                return [self._ack(src, C.MAV_MISSION_UNSUPPORTED, mtype)]
            return [self.mod.MAVLink_mission_count_message(src[0], src[1], len(self.lists[mtype]), mtype)]
        if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._send_item(src, int(msg.seq), mtype, as_int=name == "MISSION_REQUEST_INT")
        if name == "MISSION_COUNT":
            return self._start_upload(src, int(msg.count), mtype, now)
        if name in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._receive_item(src, msg, mtype, now)
        if name == "MISSION_CLEAR_ALL":
            return self._clear(src, mtype)
        if name == "MISSION_SET_CURRENT":
            if self.set_current(int(msg.seq)):
                return [self.current_message(C.MISSION_STATE_NOT_STARTED)]
            self.notices.append(f"Mission set current: no item {int(msg.seq)}")
            return []
        if name == "MISSION_ACK":
            up = self.upload
            if up is not None and up.partner == src and mtype == up.mission_type:
                # The partner gives up (MAV_MISSION_OPERATION_CANCELLED, or an error): back to idle.
                self.upload = None
                self.notices.append("Mission upload cancelled by the sender")
        return []   # a MISSION_ACK ending a download: nothing to answer

    def tick(self, now: float) -> list:
        """Re-request the awaited item after RETRY_S of silence; drop the upload after TIMEOUT_S."""
        up = self.upload
        if up is None:
            return []
        if now - up.last_progress > TIMEOUT_S:
            self.upload = None
            self.notices.append("Mission upload timed out")
            return []
        if now - up.last_request > RETRY_S:
            up.last_request = now
            return [self._request(up)]
        return []

    # ------------------------------------------------------------------ transfers
    def _ack(self, dst, result: int, mtype: int):
        return self.mod.MAVLink_mission_ack_message(dst[0], dst[1], result, mtype)

    def _request(self, up: _Upload):
        make = self.mod.MAVLink_mission_request_int_message if up.int_mode else self.mod.MAVLink_mission_request_message
        return make(up.partner[0], up.partner[1], len(up.items), up.mission_type)

    def _send_item(self, dst, seq: int, mtype: int, as_int: bool) -> list:
        items = self.lists.get(mtype)
        if items is None:
            return [self._ack(dst, C.MAV_MISSION_UNSUPPORTED, mtype)]
        if not (0 <= seq < len(items)):
            return [self._ack(dst, C.MAV_MISSION_INVALID_SEQUENCE, mtype)]
        it = items[seq]
        current = 1 if (mtype == MISSION and seq == self.current) else 0
        if as_int:
            return [self.mod.MAVLink_mission_item_int_message(
                dst[0], dst[1], seq, it.frame, it.command, current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, it.x, it.y, it.z, mtype)]
        x, y = (it.lat, it.lon) if it.frame in GLOBAL_FRAMES else (float(it.x), float(it.y))
        frame = {C.MAV_FRAME_GLOBAL_INT: C.MAV_FRAME_GLOBAL,
                 C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: C.MAV_FRAME_GLOBAL_RELATIVE_ALT}.get(it.frame, it.frame)
        return [self.mod.MAVLink_mission_item_message(
            dst[0], dst[1], seq, frame, it.command, current, it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, x, y, it.z, mtype)]

    def _start_upload(self, src, count: int, mtype: int, now: float) -> list:
        if mtype not in self.lists:
            return [self._ack(src, C.MAV_MISSION_UNSUPPORTED, mtype)]
        if self.upload is not None and self.upload.partner != src:
            self.notices.append("Mission upload busy: another transfer is running")
            return [self._ack(src, C.MAV_MISSION_DENIED, mtype)]
        if count > MAX_ITEMS:
            self.upload = None
            self.notices.append(f"Mission upload: {count} items, at most {MAX_ITEMS}")
            return [self._ack(src, C.MAV_MISSION_NO_SPACE, mtype)]
        if count <= 0:
            self.upload = None
            self._store(mtype, ())
            return [self._ack(src, C.MAV_MISSION_ACCEPTED, mtype)]
        self.upload = _Upload(src, mtype, count, [], now, now)
        return [self._request(self.upload)]

    def _receive_item(self, src, msg, mtype: int, now: float) -> list:
        up = self.upload
        if up is None or up.partner != src:
            done = self._done
            if up is None and done is not None and done == (src, mtype, int(msg.seq) + 1):
                # The last item again: the partner missed our MISSION_ACK; it is answered again (as PX4 does).
                return [self._ack(src, C.MAV_MISSION_ACCEPTED, mtype)]
            return []          # no upload from this partner (a late retry): PX4 ignores it too
        if mtype != up.mission_type:
            self.upload = None
            return [self._ack(src, C.MAV_MISSION_INVALID_SEQUENCE, mtype)]
        seq = int(msg.seq)
        up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if seq != len(up.items):
            # Out of sequence (an earlier item again, our request crossed its retry; or a later one): dropped,
            # the awaited one asked for again (the mission microservice's rule).
            return [self._request(up)]
        it = item_from_message(msg, mtype)
        bad = check_item(it)
        if bad is not None:
            self.upload = None
            self.notices.append(f"Mission item {seq} refused: {bad[1]}"[:50])
            return [self._ack(src, bad[0], mtype)]
        up.items.append(it)
        up.last_progress = up.last_request = now
        if len(up.items) < up.count:
            return [self._request(up)]
        self.upload = None
        self._done = (src, mtype, up.count)
        self._store(mtype, tuple(up.items))
        return [self._ack(src, C.MAV_MISSION_ACCEPTED, mtype)]

    def _store(self, mtype: int, items: tuple) -> None:
        if items == self.lists[mtype] and items:
            return        # the same list again: nothing changes (PX4 compares the mission's checksum)
        self.lists[mtype] = items
        if mtype == MISSION:
            self.version += 1
            marked = [it.seq for it in items if it.current]
            self.current = marked[0] if marked else 0

    def _clear(self, src, mtype: int) -> list:
        if mtype == _ALL:
            for t in self.lists:
                self._store(t, ())
        elif mtype in self.lists:
            self._store(mtype, ())
        else:
            return [self._ack(src, C.MAV_MISSION_UNSUPPORTED, mtype)]
        return [self._ack(src, C.MAV_MISSION_ACCEPTED, mtype)]
