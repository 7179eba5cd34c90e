"""Example: a user's own mission tests with the ``sitl`` fixture (the package's pytest plugin, active once the
package is installed).  Run with ``python -m pytest examples/test_hover_mission.py``."""
import pathlib

from pymavlink import mavutil

HOVER = pathlib.Path(__file__).with_name("hover.yaml")


def test_the_hover_mission_passes_its_acceptance(sitl):
    flight = sitl.fly(HOVER)                       # vehicle + companion in lockstep, a run folder under tmp_path
    assert flight.passed, flight.failure           # names the criterion a failed flight missed
    assert flight.summary["segments"][1]["type"] == "hold"
    assert (flight.run_dir / "flight.csv").exists()


def test_a_client_of_my_own_reads_the_vehicle(sitl):
    vehicle = sitl.vehicle(profile="realistic")    # the vehicle alone, in real time
    gcs = mavutil.mavlink_connection(vehicle.gcs_url, source_system=255)
    try:
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert hb.get_srcSystem() == vehicle.system_id
    finally:
        gcs.close()
