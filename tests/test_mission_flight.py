"""The flight of a stored mission (sim_bridge.vehicle.mission: legs, start, advance), against PX4's navigator.

Pure: a simulated vehicle follows the position loop's reference perfectly (its position is the
reference of the period before) or with a first-order lag; home is any object with .lat .lon .alt;
the parameters are the vehicle's defaults.  Frames: paper (x North, y West, z Up, 0 at home).
"""
from __future__ import annotations

import math
import types

import pytest
from pymavlink.dialects.v20 import common as C

from sim_bridge.params import ParamStore
from sim_bridge.vehicle import mission, navigator
from sim_bridge.vehicle.commander import MISSION as MISSION_BEHAVIOUR
from sim_bridge.vehicle.mission_protocol import MISSION, Item

HOME = types.SimpleNamespace(lat=47.397742, lon=8.545594, alt=488.0)
P = dict(ParamStore().values)
T = 0.01
T_US = 10_000
R_MEAN = 6371008.8         # m: an independent (spherical) geodesy for the test's own waypoints
REL_INT, GLOBAL_INT = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_FRAME_GLOBAL_INT
NAN = float("nan")


def latlon(north: float, east: float) -> tuple[float, float]:
    """(lat, lon) in degrees of a point ``north``, ``east`` metres from HOME."""
    lat = HOME.lat + math.degrees(north / R_MEAN)
    lon = HOME.lon + math.degrees(east / (R_MEAN * math.cos(math.radians(HOME.lat))))
    return lat, lon


def at(seq, command, north=None, east=None, z=0.0, p1=0.0, p2=0.0, p3=0.0, p4=NAN, frame=REL_INT):
    """An item as the protocol stores it (x, y: degrees * 1e7); no position: lat/lon 0 ("here")."""
    if north is None:
        x = y = 0
    else:
        lat, lon = latlon(north, east)
        x, y = int(round(lat * 1e7)), int(round(lon * 1e7))
    return Item(seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z, MISSION)


def wp(seq, north, east, z, **kw):
    return at(seq, C.MAV_CMD_NAV_WAYPOINT, north, east, z, **kw)


def do(seq, command, p1=0.0, p2=0.0):
    return Item(seq, C.MAV_FRAME_MISSION, command, 0, 1, p1, p2, 0.0, 0.0, 0, 0, 0.0, MISSION)


class Sim:
    """A vehicle flying a mission: its position follows the reference (perfectly, or lagging by ``lag`` s)."""

    def __init__(self, items, pos=(0.0, 0.0, 5.0), psi=0.0, lag=None, ground=False, landed=False, params=None):
        self.params = dict(P, **(params or {}))
        self.plan = mission.legs(items, HOME)
        self.pos = list(pos)
        self.ref = navigator.Reference(MISSION_BEHAVIOUR, pos[0], pos[1], pos[2], psi)
        self.lag, self.ground, self.landed = lag, ground, landed
        self.run = mission.start(1, 0, self.plan, landed, self.params)
        self.t_us = 0
        self.reached: list[tuple[int, int]] = []       # (t_us, seq)
        self.then = None
        self.log = []                                   # (t_us, pos given to advance, ref after it, reached)

    def step(self):
        pos = tuple(self.pos)
        self.run, self.ref, reached, then = mission.advance(self.run, self.ref, self.plan, pos, self.t_us, T,
                                                            self.params, self.landed, self.ground)
        self.reached += [(self.t_us, s) for s in reached]
        self.log.append((self.t_us, pos, self.ref, reached))
        if then is not None:
            self.then = then
        tgt = (self.ref.x, self.ref.y, self.ref.z)
        if self.lag is None:
            self.pos = list(tgt)
        else:
            a = T / self.lag
            self.pos = [p + a * (r - p) for p, r in zip(self.pos, tgt)]
        if self.ground:
            self.pos[2] = max(self.pos[2], 0.0)
            # The land detector's contact: within 2 cm of the ground; taken off above 10 cm.
            if self.pos[2] <= 0.02:
                self.landed = True
            elif self.pos[2] > 0.1:
                self.landed = False
        self.t_us += T_US
        return reached

    def fly(self, seconds, until=None):
        for _ in range(int(round(seconds / T))):
            self.step()
            if until is not None and until(self):
                return True
        return False

    def seqs(self):
        return [s for _, s in self.reached]

    def when(self, seq):
        return next(t for t, s in self.reached if s == seq)

    def entry(self, t_us):
        return next(e for e in self.log if e[0] == t_us)


def done(sim):
    return sim.run.phase == "done"


# ------------------------------------------------------------------------------------------- geodesy
def test_waypoints_map_to_the_paper_frame_about_home():
    north = mission.legs([wp(0, 10.0, 0.0, 5.0)], HOME)[0]
    assert (north.kind, north.seq) == ("goto", 0)
    assert north.x == pytest.approx(10.0, abs=0.03) and north.y == pytest.approx(0.0, abs=1e-3)
    assert north.z == 5.0
    east = mission.legs([wp(0, 0.0, 10.0, 5.0)], HOME)[0]
    assert east.x == pytest.approx(0.0, abs=1e-3) and east.y == pytest.approx(-10.0, abs=0.03)
    sw = mission.legs([wp(0, -30.0, -40.0, 5.0)], HOME)[0]
    assert sw.x == pytest.approx(-30.0, abs=0.1) and sw.y == pytest.approx(40.0, abs=0.1)


def test_altitudes_are_above_home_in_either_global_frame():
    rel = mission.legs([wp(0, 1.0, 1.0, 7.0, frame=REL_INT)], HOME)[0]
    amsl = mission.legs([wp(0, 1.0, 1.0, HOME.alt + 7.0, frame=GLOBAL_INT)], HOME)[0]
    assert rel.z == pytest.approx(7.0) and amsl.z == pytest.approx(7.0)
    assert (rel.x, rel.y) == pytest.approx((amsl.x, amsl.y))


def test_the_yaw_of_an_item_is_the_ned_heading_turned_to_the_paper_frame():
    east = mission.legs([wp(0, 5.0, 0.0, 5.0, p4=90.0)], HOME)[0]          # facing east (NED yaw +90 deg)
    assert math.remainder(east.psi + math.pi / 2, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    keep = mission.legs([wp(0, 5.0, 0.0, 5.0, p4=NAN)], HOME)[0]
    assert keep.psi is None


# ------------------------------------------------------------------------------------------ take-off
def test_takeoff_climbs_at_tko_speed_and_is_reached_within_15_cm():
    sim = Sim([at(0, C.MAV_CMD_NAV_TAKEOFF, z=5.0), wp(1, 0.0, 0.0, 5.0)], pos=(0.0, 0.0, 0.0), ground=True,
              landed=True)
    assert sim.run.implicit_takeoff is None               # the mission starts with its own take-off
    sim.step()
    assert sim.ref.z == pytest.approx(P["MPC_TKO_SPEED"] * T)
    assert sim.fly(10.0, until=lambda s: 0 in s.seqs())
    t, pos, ref, _ = sim.entry(sim.when(0))
    assert pos[2] >= 5.0 - 0.15
    assert ref.x == 0.0 and ref.y == 0.0                  # straight up
    assert t / 1e6 == pytest.approx(5.0 / P["MPC_TKO_SPEED"], abs=0.05)
    # Not before: every earlier period was lower than 15 cm below the altitude.
    assert all(e[1][2] < 5.0 - 0.15 or e[2].z < 5.0 for e in sim.log if e[0] < t)


def test_takeoff_with_a_lagging_vehicle_waits_for_the_vehicle():
    sim = Sim([at(0, C.MAV_CMD_NAV_TAKEOFF, z=5.0), wp(1, 0.0, 0.0, 5.0)], pos=(0.0, 0.0, 0.0), lag=0.8,
              ground=True, landed=True)
    assert sim.fly(20.0, until=lambda s: 0 in s.seqs())
    t, pos, _, _ = sim.entry(sim.when(0))
    assert pos[2] >= 5.0 - 0.15
    prev = sim.entry(t - T_US)
    assert prev[1][2] < 5.0 - 0.15                        # reached at the first period the vehicle was there
    assert t / 1e6 > 5.0 / P["MPC_TKO_SPEED"] + 0.5       # later than the reference got there


# ------------------------------------------------------------------------------------------ waypoints
def test_waypoints_are_reached_in_order_at_cruise_speed():
    items = [wp(0, 10.0, 0.0, 5.0), wp(1, 10.0, 10.0, 8.0), wp(2, 0.0, 10.0, 8.0), wp(3, 0.0, 0.0, 5.0)]
    sim = Sim(items)
    assert sim.fly(120.0, until=done)
    assert sim.seqs() == [0, 1, 2, 3]
    times = [sim.when(s) for s in range(4)]
    assert times == sorted(times)
    for seq, leg in enumerate(sim.plan):
        _, pos, ref, _ = sim.entry(sim.when(seq))
        assert math.hypot(pos[0] - leg.x, pos[1] - leg.y) <= P["NAV_ACC_RAD"]
        assert abs(pos[2] - leg.z) <= P["NAV_MC_ALT_RAD"]
        assert (ref.x, ref.y, ref.z) == pytest.approx((leg.x, leg.y, leg.z))
    # The first leg: a straight line north at MPC_XY_CRUISE.
    steps = [(b[2].x - a[2].x, b[2].y - a[2].y) for a, b in zip(sim.log[:200], sim.log[1:201])]
    assert all(math.hypot(dx, dy) == pytest.approx(P["MPC_XY_CRUISE"] * T, rel=1e-6) for dx, dy in steps)
    assert all(abs(dy) < 1e-9 for _, dy in steps)
    # Climbs at most MPC_Z_V_AUTO_UP, descends at most MPC_Z_V_AUTO_DN.
    dz = [b[2].z - a[2].z for a, b in zip(sim.log, sim.log[1:])]
    assert max(dz) <= P["MPC_Z_V_AUTO_UP"] * T + 1e-9
    assert min(dz) >= -P["MPC_Z_V_AUTO_DN"] * T - 1e-9
    # After the last item: the mission is complete and the vehicle holds there.
    final = sim.ref
    sim.fly(2.0)
    assert sim.ref == final and sim.seqs() == [0, 1, 2, 3]


def test_the_hold_time_param1_is_waited_at_the_waypoint():
    items = [wp(0, 6.0, 0.0, 5.0, p1=3.0), wp(1, 6.0, 6.0, 5.0), at(2, C.MAV_CMD_NAV_LOITER_TIME, 0.0, 6.0, 5.0, p1=1.5)]
    sim = Sim(items)
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1, 2]
    for seq, hold in ((0, 3.0), (2, 1.5)):
        leg = sim.plan[seq]
        arrived = next(e[0] for e in sim.log
                       if (e[2].x, e[2].y, e[2].z) == pytest.approx((leg.x, leg.y, leg.z))
                       and math.hypot(e[1][0] - leg.x, e[1][1] - leg.y) <= P["NAV_ACC_RAD"])
        waited = (sim.when(seq) - arrived) / 1e6
        assert hold - 1e-9 <= waited <= hold + 2 * T
        # The reference holds at the waypoint all the while.
        held = [e[2] for e in sim.log if arrived <= e[0] <= sim.when(seq)]
        assert all((r.x, r.y, r.z) == pytest.approx((leg.x, leg.y, leg.z)) for r in held)


@pytest.mark.parametrize("p2, nav_acc_rad, radius", [
    (0.3, 2.0, 0.3),       # the item's acceptance radius
    (0.0, 2.0, 2.0),       # none given: NAV_ACC_RAD
    (0.0, 0.5, 0.5),
    (5.0, 2.0, 5.0),       # larger than NAV_ACC_RAD: still the item's
])
def test_acceptance_radius_is_param2_or_nav_acc_rad(p2, nav_acc_rad, radius):
    # A vehicle lagging 3 s trails the reference by 6 m at cruise speed: it comes within each radius only
    # after the reference is at the waypoint.
    sim = Sim([wp(0, 12.0, 0.0, 5.0, p2=p2), wp(1, 12.0, 12.0, 5.0)], lag=3.0, params={"NAV_ACC_RAD": nav_acc_rad})
    assert sim.fly(60.0, until=lambda s: 0 in s.seqs())
    leg = sim.plan[0]
    assert leg.radius == (p2 if p2 > 0 else None)

    def dist(e):
        return math.hypot(e[1][0] - leg.x, e[1][1] - leg.y)

    def ref_there(e):
        return (e[2].x, e[2].y) == pytest.approx((leg.x, leg.y))

    t = sim.when(0)
    assert dist(sim.entry(t)) <= radius
    # Reached at the first period with the reference there and the vehicle within the radius.
    first = next(e for e in sim.log if ref_there(e) and dist(e) <= radius)
    assert first[0] == t
    waited = [e for e in sim.log if ref_there(e) and e[0] < t]
    assert waited and all(dist(e) > radius for e in waited)
    if radius > nav_acc_rad:
        assert dist(sim.entry(t)) > nav_acc_rad          # the item's radius, not NAV_ACC_RAD
    if radius < nav_acc_rad:
        assert any(dist(e) <= nav_acc_rad for e in waited)


def test_do_change_speed_sets_the_speed_of_the_following_legs():
    items = [wp(0, 10.0, 0.0, 5.0), do(1, C.MAV_CMD_DO_CHANGE_SPEED, 1.0, 5.0), wp(2, 30.0, 0.0, 5.0),
             do(3, C.MAV_CMD_DO_CHANGE_SPEED, 1.0, -1.0), wp(4, 50.0, 0.0, 5.0)]
    sim = Sim(items)
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1, 2, 3, 4]
    assert sim.when(1) - sim.when(0) <= T_US                # reached at once
    assert sim.when(3) - sim.when(2) <= T_US

    def speeds(t_from, t_to):
        seg = [e for e in sim.log if t_from < e[0] < t_to]
        return [math.hypot(b[2].x - a[2].x, b[2].y - a[2].y) / T for a, b in zip(seg, seg[1:])]

    before = speeds(0, sim.when(0) - 50 * T_US)
    assert before and all(v == pytest.approx(P["MPC_XY_CRUISE"], rel=1e-6) for v in before)
    after = speeds(sim.when(1) + T_US, sim.when(2) - 50 * T_US)
    assert after and max(after) == pytest.approx(5.0, rel=1e-6)
    assert all(v == pytest.approx(5.0, rel=1e-6) for v in after[1:])
    kept = speeds(sim.when(3) + T_US, sim.when(4) - 50 * T_US)     # -1: no change
    assert kept and all(v == pytest.approx(5.0, rel=1e-6) for v in kept[1:])


def test_payload_commands_are_reached_at_once():
    items = [wp(0, 8.0, 0.0, 5.0), do(1, C.MAV_CMD_IMAGE_START_CAPTURE, 0.0, 2.0),
             do(2, C.MAV_CMD_DO_MOUNT_CONTROL, -45.0, 0.0), do(3, C.MAV_CMD_DO_SET_ROI_NONE), wp(4, 8.0, 8.0, 5.0)]
    sim = Sim(items)
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1, 2, 3, 4]
    assert sim.plan[1].kind == sim.plan[2].kind == sim.plan[3].kind == "skip"
    t1 = sim.when(1)
    assert sim.when(2) == sim.when(3) == t1 and t1 - sim.when(0) <= T_US
    # No pause: the reference moves on toward item 4 in the same period.
    _, _, ref, _ = sim.entry(t1)
    assert ref.y < 0.0


def test_loiter_unlimited_never_completes():
    items = [wp(0, 5.0, 0.0, 5.0), at(1, C.MAV_CMD_NAV_LOITER_UNLIM, 5.0, 5.0, 6.0), wp(2, 0.0, 0.0, 5.0)]
    sim = Sim(items)
    assert not sim.fly(120.0, until=done)
    assert sim.seqs() == [0]
    assert sim.run.index == 1 and sim.run.phase == "hold"
    leg = sim.plan[1]
    assert leg.hold_s == math.inf
    assert (sim.ref.x, sim.ref.y, sim.ref.z) == pytest.approx((leg.x, leg.y, 6.0))


# ---------------------------------------------------------------------------------------------- land
def test_land_flies_to_its_position_then_descends_until_landed_on_the_ground():
    items = [wp(0, 6.0, 0.0, 5.0), at(1, C.MAV_CMD_NAV_LAND, 6.0, 6.0, 0.0)]
    sim = Sim(items, ground=True)
    assert sim.plan[1].kind == "land"
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1]
    land = sim.plan[1]
    assert sim.landed
    t, pos, _, _ = sim.entry(sim.when(1))
    assert pos[2] <= 0.02
    assert math.hypot(pos[0] - land.x, pos[1] - land.y) <= P["NAV_ACC_RAD"]
    # Horizontally first, at the altitude of the approach ...
    going = [e for e in sim.log if sim.when(0) < e[0] and math.hypot(e[2].x - land.x, e[2].y - land.y) > 1e-6]
    assert going and all(e[2].z == pytest.approx(5.0) for e in going)
    # ... then straight down at MPC_LAND_SPEED.
    down = [e for e in sim.log if e[0] > going[-1][0] and 0.05 < e[2].z < 4.95]
    assert down
    assert all((e[2].x, e[2].y) == pytest.approx((land.x, land.y)) for e in down)
    dz = [b[2].z - a[2].z for a, b in zip(down, down[1:])]
    assert all(d == pytest.approx(-P["MPC_LAND_SPEED"] * T, rel=1e-6) for d in dz)
    # Not reached before the touchdown.
    assert all(1 not in e[3] for e in sim.log if e[0] < t)


def test_land_without_a_position_descends_where_the_vehicle_is():
    sim = Sim([at(0, C.MAV_CMD_NAV_LAND)], pos=(3.0, -2.0, 4.0), ground=True)
    assert sim.fly(30.0, until=done)
    assert sim.seqs() == [0] and sim.landed
    assert (sim.ref.x, sim.ref.y) == (3.0, -2.0)


def test_land_without_ground_descends_to_the_home_altitude_and_completes_there():
    sim = Sim([wp(0, 4.0, 0.0, 3.0), at(1, C.MAV_CMD_NAV_LAND, 4.0, 0.0, 0.0)], ground=False)
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1]
    assert min(e[2].z for e in sim.log) == 0.0             # never below home
    t, pos, ref, _ = sim.entry(sim.when(1))
    assert ref.z <= 0.0 and pos[2] <= 0.02
    assert all(1 not in e[3] for e in sim.log if e[0] < t)


# ----------------------------------------------------------------------------------------------- rtl
def test_return_to_launch_item_hands_over_to_rtl():
    items = [wp(0, 5.0, 0.0, 5.0), at(1, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=C.MAV_FRAME_MISSION),
             wp(2, 20.0, 20.0, 5.0)]
    sim = Sim(items)
    assert sim.plan[1].kind == "rtl"
    assert sim.fly(30.0, until=lambda s: s.then is not None)
    assert sim.then == "rtl"
    assert sim.seqs() == [0, 1]
    assert sim.when(1) - sim.when(0) <= T_US
    assert sim.run.phase == "done"
    sim.then = None
    sim.fly(5.0)
    assert sim.seqs() == [0, 1] and sim.then is None     # item 2 is not flown


# ------------------------------------------------------------------------------------ implicit take-off
@pytest.mark.parametrize("wp_alt, takeoff_alt", [
    (10.0, 10.0),                   # the first waypoint is higher than MIS_TAKEOFF_ALT
    (1.0, P["MIS_TAKEOFF_ALT"]),    # lower: MIS_TAKEOFF_ALT
])
def test_a_mission_started_on_the_ground_without_takeoff_climbs_first(wp_alt, takeoff_alt):
    items = [do(0, C.MAV_CMD_DO_CHANGE_SPEED, 1.0, 3.0), wp(1, 10.0, 0.0, wp_alt), wp(2, 10.0, 10.0, wp_alt)]
    sim = Sim(items, pos=(0.0, 0.0, 0.0), ground=True, landed=True)
    assert sim.run.implicit_takeoff == pytest.approx(takeoff_alt)
    climbed = sim.fly(30.0, until=lambda s: s.run.implicit_takeoff is None)
    assert climbed
    climb = sim.log
    assert all(e[3] == () for e in climb)                       # no item reached while climbing
    assert all((e[2].x, e[2].y) == (0.0, 0.0) for e in climb)   # straight up
    assert takeoff_alt - 0.15 <= max(e[2].z for e in climb) <= takeoff_alt
    assert climb[-1][1][2] >= takeoff_alt - 0.15                # done within 15 cm of the altitude
    dz = [b[2].z - a[2].z for a, b in zip(climb, climb[1:]) if b[2].z < takeoff_alt]
    assert all(d == pytest.approx(P["MPC_TKO_SPEED"] * T, rel=1e-6) for d in dz)
    assert sim.fly(60.0, until=done)
    assert sim.seqs() == [0, 1, 2]
    _, pos, _, _ = sim.entry(sim.when(1))
    assert abs(pos[2] - wp_alt) <= P["NAV_MC_ALT_RAD"]


def test_no_implicit_takeoff_in_the_air_or_with_a_takeoff_item():
    plan = mission.legs([wp(0, 10.0, 0.0, 5.0)], HOME)
    assert mission.start(1, 0, plan, False, P).implicit_takeoff is None
    plan = mission.legs([at(0, C.MAV_CMD_NAV_TAKEOFF, z=4.0), wp(1, 10.0, 0.0, 5.0)], HOME)
    assert mission.start(1, 0, plan, True, P).implicit_takeoff is None
    run = mission.start(7, 1, plan, False, P)
    assert (run.version, run.index, run.phase) == (7, 1, "go")


def test_mis_takeoff_alt_is_the_implicit_takeoff_altitude():
    plan = mission.legs([wp(0, 10.0, 0.0, 1.0)], HOME)
    run = mission.start(1, 0, plan, True, dict(P, MIS_TAKEOFF_ALT=6.0))
    assert run.implicit_takeoff == pytest.approx(6.0)


# ------------------------------------------------------------------------------------ edge cases
def test_do_change_speed_minus_two_returns_to_the_default_speed():
    # MAV_CMD_DO_CHANGE_SPEED param2: "-1 indicates no change, -2 indicates return to default vehicle speed".
    items = [do(0, C.MAV_CMD_DO_CHANGE_SPEED, 1.0, 5.0), wp(1, 20.0, 0.0, 5.0),
             do(2, C.MAV_CMD_DO_CHANGE_SPEED, 1.0, -2.0), wp(3, 40.0, 0.0, 5.0)]
    sim = Sim(items)
    assert sim.fly(60.0, until=done)
    seg = [e for e in sim.log if sim.when(2) + T_US < e[0] < sim.when(3) - 50 * T_US]
    v = [math.hypot(b[2].x - a[2].x, b[2].y - a[2].y) / T for a, b in zip(seg, seg[1:])]
    assert v and all(u == pytest.approx(P["MPC_XY_CRUISE"], rel=1e-6) for u in v)


def test_a_takeoff_item_below_the_vehicle_is_reached_at_once_without_a_step_down():
    # PX4 (MissionBlock::is_mission_item_reached, NAV_CMD_TAKEOFF on a multicopter): reached once the
    # vehicle is above the take-off altitude less the acceptance; the set-point does not jump down to it.
    sim = Sim([at(0, C.MAV_CMD_NAV_TAKEOFF, z=5.0), wp(1, 20.0, 0.0, 10.0)], pos=(0.0, 0.0, 10.0))
    sim.step()
    assert sim.seqs() == [0]
    sim.fly(5.0)
    dz = [b[2].z - a[2].z for a, b in zip(sim.log, sim.log[1:])]
    assert min(e[2].z for e in sim.log) >= 10.0 - P["NAV_MC_ALT_RAD"]
    assert all(abs(d) <= P["MPC_Z_V_AUTO_UP"] * T + 1e-9 for d in dz)


def test_land_without_ground_completes_when_the_vehicle_is_down_not_its_reference():
    # The module says a land is "reached when the land detector reports landed"; without ground the land
    # detector's landed is the vehicle within 2 cm of the home altitude.
    sim = Sim([at(0, C.MAV_CMD_NAV_LAND)], pos=(0.0, 0.0, 3.0), lag=1.0, ground=False)
    assert sim.fly(30.0, until=done)
    _, pos, _, _ = sim.entry(sim.when(0))
    assert pos[2] <= 0.05
