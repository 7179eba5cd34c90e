"""A landed vehicle sits level and takes off again, any number of times (MAVSDK, the native wheel).

PX4's land detector and a real airframe's legs leave a landed multicopter level on the ground; the
vehicle's ground contact does the same (roll and pitch those of the ground plane, the heading kept), so
every take-off after a landing starts as the first one did.  One realistic vehicle, free-running at 8x
real time, its offboard link to MAVSDK: five take-offs in a row, each by ``action.takeoff`` and every
other one followed by an offboard velocity climb, each landing checked level within 1 degree.
"""
from __future__ import annotations

import math
import time

import pytest

from sim_bridge.harness import VehicleProcess, free_udp_port, mavsdk_autopilot

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

SPEED = 8.0


def _until(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _attitude(tel):
    def read():
        e = tel.attitude_euler()
        return e if math.isfinite(e.roll_deg) and math.isfinite(e.pitch_deg) else None
    return read


@pytest.fixture(scope="module")
def drone(tmp_path_factory):
    cfg = tmp_path_factory.mktemp("retakeoff") / "vehicle.yaml"
    cfg.write_text(f"freewheel_speed: {SPEED}\n")
    po = free_udp_port()
    vp = VehicleProcess(["--profile", "realistic", "--instance", "11", "--config", str(cfg),
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}"])
    try:
        with mavsdk_autopilot(po) as system:
            yield Action(system), Telemetry(system), Offboard(system)
    finally:
        vp.stop()


def test_five_take_offs_in_a_row_each_from_a_level_landing(drone):
    action, tel, off = drone
    landed_attitudes = []
    for i in range(5):
        _until(lambda: not tel.armed(), 20, f"disarmed before take-off {i + 1}")
        a = _until(_attitude(tel), 5, "an attitude")
        landed_attitudes.append((a.roll_deg, a.pitch_deg))
        assert abs(a.roll_deg) < 1.0 and abs(a.pitch_deg) < 1.0, (i, landed_attitudes)
        action.arm()
        action.takeoff()
        _until(lambda: tel.position().relative_altitude_m > 2.3, 40 / SPEED + 5, f"take-off {i + 1}'s altitude")
        if i % 2 == 1:                   # an offboard velocity climb from the take-off hold
            alt0 = tel.position().relative_altitude_m
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.5, 0.0))
            off.start()
            _until(lambda: tel.position().relative_altitude_m > alt0 + 0.8, 20 / SPEED + 5,
                   f"the velocity climb after take-off {i + 1}")
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            off.stop()
        action.land()
        _until(lambda: tel.position().relative_altitude_m < 0.05, 60 / SPEED + 5, f"landing {i + 1}")
    _until(lambda: not tel.armed(), 20, "disarmed after the last landing")
    a = _until(_attitude(tel), 5, "an attitude")
    assert abs(a.roll_deg) < 1.0 and abs(a.pitch_deg) < 1.0, (a.roll_deg, a.pitch_deg)
