"""Telemetry messages of the SITL vehicle, built from :class:`sim_bridge.vehicle.Vehicle` state.

Published estimates (ODOMETRY, ATTITUDE*, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT) carry the configured measurement noise on the six
measured outputs; SIM_STATE is the noise-free ground truth.  ODOMETRY
follows the MAVLink definition as PX4 fills it: pose in MAV_FRAME_LOCAL_NED,
twist in the child frame MAV_FRAME_BODY_FRD (so vx, vy, vz are body-frame
velocities; LOCAL_POSITION_NED has the NED ones), body rates FRD.

Default rates (Hz) are PX4's (``src/modules/mavlink/mavlink_main.cpp``,
``Mavlink::configure_streams_to_default``): the onboard-mode link for the offboard API, and the
SITL-tuned GCS link (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``).
"""
from __future__ import annotations

import math
import struct

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs import dialect, frames
from mavlink_defs.px4 import base_mode_for, custom_mode

__all__ = ["OFFBOARD_RATES", "GCS_RATES", "WALL_PACED", "BUILDERS", "FRAME_BUILDERS", "MESSAGE_IDS", "MESSAGE_NAMES",
           "autopilot_version", "protocol_version", "mission_current", "FLIGHT_SW_VERSION", "CAPABILITIES",
           "hardware_uid"]

# name: Hz (0 = off by default, but available through SET_MESSAGE_INTERVAL / REQUEST_MESSAGE).  GPS_RAW_INT is
# "unlimited" in PX4's onboard mode (every fix of the receiver): the simulated receiver gives 10 fixes a second.
# MISSION_CURRENT is also sent at once whenever the current item or the mission state changes (as PX4's
# mission manager does).  SYSTEM_TIME on the GCS link: PX4's normal mode leaves it off; sent at 1 Hz here as on
# the onboard link, since a ground station sets its clock from it.
OFFBOARD_RATES = {
    "ODOMETRY": 30.0,   # first: the lockstep answer depends on it
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0, "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0, "HOME_POSITION": 0.5, "BATTERY_STATUS": 0.5,
    "GPS_RAW_INT": 10.0, "SYSTEM_TIME": 1.0, "VFR_HUD": 10.0, "ALTITUDE": 10.0, "MISSION_CURRENT": 1.0,
    "POSITION_TARGET_LOCAL_NED": 10.0, "ESTIMATOR_STATUS": 1.0, "SERVO_OUTPUT_RAW": 10.0,
    "ADRC_ESO_STATE": 10.0, "SIM_STATE": 0.0,
}
GCS_RATES = {
    "ODOMETRY": 0.0,
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 50.0, "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 50.0, "HOME_POSITION": 0.5, "BATTERY_STATUS": 0.5,
    "GPS_RAW_INT": 1.0, "SYSTEM_TIME": 1.0, "VFR_HUD": 4.0, "ALTITUDE": 1.0, "MISSION_CURRENT": 1.0,
    "POSITION_TARGET_LOCAL_NED": 50.0, "ESTIMATOR_STATUS": 0.5, "SERVO_OUTPUT_RAW": 50.0,
    "ADRC_ESO_STATE": 10.0, "SIM_STATE": 0.0,
}

# On a wall-clock paced link (the GCS link in lockstep) these follow the wall clock; the rest sim time.
WALL_PACED = frozenset({"ODOMETRY", "ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "LOCAL_POSITION_NED",
                        "GLOBAL_POSITION_INT", "ADRC_ESO_STATE", "SIM_STATE", "POSITION_TARGET_LOCAL_NED",
                        "SERVO_OUTPUT_RAW"})

_NAN = float("nan")
_NAN_COV = [_NAN] + [0.0] * 20

# PX4's capability bits (MM send_autopilot_capabilities) that this vehicle really serves: the mission protocol
# (float and int items; mission, fence and rally lists), PARAM_FLOAT, COMMAND_INT, PARAM_ENCODE_BYTEWISE,
# SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, MAVLINK2.  Not claimed: FTP, SET_POSITION_TARGET_GLOBAL_INT,
# SET_ACTUATOR_TARGET.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF   # reported as 1.15.0 release (type 255 = official)

# SYS_STATUS sensors present, enabled and healthy: the IMU, baro, GPS, the control loops, outputs, AHRS, battery.
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def heartbeat(v, mod):
    return mod.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         base_mode_for(v.main, v.armed), custom_mode(v.main, v.sub),
                                         v.system_status(), 3)   # mavlink_version: 3 (the field's fixed value)


def _u16(n):
    return min(int(n), 65535)


def sys_status(v, mod):
    """SYS_STATUS; errors_comm counts every inbound message the gate rejected, errors_count1..4 by kind:
    1 framing (garbage, truncated, bad flags, bad CRC), 2 addressed to another system or component,
    3 field values (NaN/Inf, failed validation), 4 unknown id, undecodable or bad signature."""
    health = SENSORS | (PREARM_CHECK if v.arming_blocker() is None else 0)
    present = SENSORS | PREARM_CHECK
    r = v.rx_rejected
    e1 = r["garbage"] + r["truncated"] + r["bad_flags"] + r["bad_crc"]
    e2 = r["other_target"]
    e3 = r["non_finite"] + r["invalid"]
    e4 = r["unknown_id"] + r["malformed"] + r["bad_signature"] + r["unsigned"]
    return mod.MAVLink_sys_status_message(present, present, health, 100, 16200, 500 if v.armed else 50, 95,
                                          0, _u16(e1 + e2 + e3 + e4), _u16(e1), _u16(e2), _u16(e3), _u16(e4))


def extended_sys_state(v, mod):
    return mod.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, v.landed_state())


def _odometry_values(v):
    (x, y, z), q, (vn, ve, vd), (p, qr, r), _ = v.published_state()
    # twist in the body FRD frame (child_frame_id): R^T v_ned
    bx, by, bz = _ned_to_body(q, vn, ve, vd)
    return x, y, z, q, bx, by, bz, p, qr, r


def odometry(v, mod):
    x, y, z, q, bx, by, bz, p, qr, r = _odometry_values(v)
    return mod.MAVLink_odometry_message(v.t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, x, y, z,
                                        list(q), bx, by, bz, p, qr, r, _NAN_COV, _NAN_COV, v.reset_counter,
                                        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)


_ODOMETRY_FRAME = dialect.frame_packer(dialect.load().MAVLink_odometry_message)


def odometry_frame(v, mav) -> bytes:
    """The frame of :func:`odometry` for link ``mav``, packed without a message object (every period)."""
    x, y, z, q, bx, by, bz, p, qr, r = _odometry_values(v)
    return _ODOMETRY_FRAME(mav, v.t_us, x, y, z, q[0], q[1], q[2], q[3], bx, by, bz, p, qr, r, *_NAN_COV, *_NAN_COV,
                           mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, v.reset_counter,
                           mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)


def attitude(v, mod):
    _, _, _, (p, qr, r), (roll, pitch, yaw) = v.published_state()
    return mod.MAVLink_attitude_message(v.time_boot_ms, roll, pitch, yaw, p, qr, r)


def attitude_quaternion(v, mod):
    _, q, _, (p, qr, r), _ = v.published_state()
    return mod.MAVLink_attitude_quaternion_message(v.time_boot_ms, q[0], q[1], q[2], q[3], p, qr, r, [0.0] * 4)


def attitude_target(v, mod):
    q, thrust = v.attitude_target_ned()
    return mod.MAVLink_attitude_target_message(v.time_boot_ms, 0, list(q), 0.0, 0.0, 0.0, thrust)


def local_position_ned(v, mod):
    (x, y, z), _, (vn, ve, vd), _, _ = v.published_state()
    return mod.MAVLink_local_position_ned_message(v.time_boot_ms, x, y, z, vn, ve, vd)


def _geodetic(v, north, east, down):
    return frames.ned_to_geodetic(v.cfg.home, north, east, down)


def _clamp_i32(x):
    return int(max(-2147483648, min(2147483647, round(x))))


def _clamp_i16(x):
    return int(max(-32768, min(32767, round(x))))


def global_position_int(v, mod):
    (x, y, z), _, (vn, ve, vd), _, (_, _, yaw) = v.published_state()
    lat, lon, alt = _geodetic(v, x, y, z)
    hdg = int(round(math.degrees(yaw) * 100)) % 36000
    return mod.MAVLink_global_position_int_message(v.time_boot_ms, _clamp_i32(lat * 1e7), _clamp_i32(lon * 1e7),
                                                   _clamp_i32(alt * 1000), _clamp_i32(-z * 1000), _clamp_i16(vn * 100),
                                                   _clamp_i16(ve * 100), _clamp_i16(vd * 100), hdg)


def home_position(v, mod):
    h = v.cfg.home
    return mod.MAVLink_home_position_message(int(round(h.lat * 1e7)), int(round(h.lon * 1e7)), int(round(h.alt * 1000)),
                                             0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, v.t_us)


def battery_status(v, mod):
    cells = [4050] * 4 + [65535] * 6
    return mod.MAVLink_battery_status_message(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500,
                                              cells, 500 if v.armed else 50, -1, -1, 95, 0,
                                              mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0],
                                              mavlink.MAV_BATTERY_MODE_UNKNOWN, 0)


def sim_state(v, mod):
    (x, y, z), q, (vn, ve, vd), (p, qr, r), (roll, pitch, yaw) = v.true_state()
    lat, lon, alt = _geodetic(v, x, y, z)
    return mod.MAVLink_sim_state_message(q[0], q[1], q[2], q[3], roll, pitch, yaw, 0.0, 0.0, -v.g, p, qr, r,
                                         lat, lon, alt, 0.0, 0.0, vn, ve, vd, _clamp_i32(lat * 1e7),
                                         _clamp_i32(lon * 1e7))


def adrc_eso_state(v, mod):
    """The attitude loop's observers; ``disturbance``: z3 times the inertia about each axis, the torque in N m;
    ``external``: NaN (a position-loop field)."""
    tel = v.att.telemetry()
    z1 = [c[0] for c in tel]
    z2 = [c[1] for c in tel]
    z3 = [c[2] for c in tel]
    u0 = [c[3] for c in tel]
    kind = int(v.params.get("ATT_CTRL"))
    inertia = (v.params.get("SIH_IXX"), v.params.get("SIH_IYY"), v.params.get("SIH_IZZ"))    # the flown airframe's
    return mod.MAVLink_adrc_eso_state_message(v.t_us, z1, z2, z3, u0, kind, [j * d for j, d in zip(inertia, z3)],
                                              [math.nan] * 3)


def hardware_uid(sysid: int) -> bytes:
    """AUTOPILOT_VERSION.uid2 (18 bytes) of the vehicle with system id ``sysid``: "ADRC-SITL" and the id, so
    that several instances beside one ground station are told apart (as real boards' serial numbers are)."""
    return (b"ADRC-SITL" + struct.pack(">I", sysid)).ljust(18, b"\0")


def autopilot_version(v, mod):
    uid = 0x4144524300000000 + v.sysid  # "ADRC" + system id
    return mod.MAVLink_autopilot_version_message(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, uid, list(hardware_uid(v.sysid)))


def gps_raw_int(v, mod):
    """A 3D fix at the estimated position (PX4 SITL's simulated receiver: 10 satellites, eph 0.9 m, epv 1.8 m)."""
    (x, y, z), _, (vn, ve, vd), _, _ = v.published_state()
    lat, lon, alt = _geodetic(v, x, y, z)
    vel = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000 if vel > 0.1 else 65535
    return mod.MAVLink_gps_raw_int_message(v.t_us, mavlink.GPS_FIX_TYPE_3D_FIX, _clamp_i32(lat * 1e7),
                                           _clamp_i32(lon * 1e7), _clamp_i32(alt * 1000), 90, 180,
                                           min(int(round(vel * 100)), 65534), cog, 10, _clamp_i32(alt * 1000),
                                           900, 1800, 100, 0, 0)


def system_time(v, mod):
    """The vehicle's clock: boot time plus simulation time (so lockstep runs keep the simulated day)."""
    return mod.MAVLink_system_time_message(v.boot_unix_us + v.t_us, v.time_boot_ms & 0xFFFFFFFF)


def vfr_hud(v, mod):
    (x, y, z), _, (vn, ve, vd), _, (_, _, yaw) = v.published_state()
    _, _, alt = _geodetic(v, x, y, z)
    _, thrust = v.attitude_target_ned()
    heading = int(round(math.degrees(yaw))) % 360
    ground = math.hypot(vn, ve)
    return mod.MAVLink_vfr_hud_message(ground, ground, heading, min(int(round(thrust * 100)), 100) if v.armed else 0,
                                       alt, -vd)


def altitude(v, mod):
    (x, y, z), _, _, _, _ = v.published_state()
    _, _, alt = _geodetic(v, x, y, z)
    if v.prof.ground:     # flat ground at home: the terrain altitude and the clearance above it are known
        terrain, clearance = v.cfg.home.alt, -z
    else:                 # MAVLink's "unknown" values
        terrain, clearance = -1000.0, -1.0
    return mod.MAVLink_altitude_message(v.t_us, alt, alt, -z, -z, terrain, clearance)


_POS_TARGET_NONE = 0xFFF & ~(1 << 9)      # every field ignored: the built-in position loop is not flying


def position_target_local_ned(v, mod):
    """The built-in position loop's (shaped) reference while it flies (auto modes, position and velocity
    set-points), NED: its position, velocity and yaw, as PX4 reports its trajectory set-point; every field
    ignored otherwise (attitude offboard: the companion's loop flies)."""
    ref = v.position_reference
    if ref is None:
        return mod.MAVLink_position_target_local_ned_message(v.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED,
                                                             _POS_TARGET_NONE, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    x, y, z, psi = ref
    vx, vy, vz = v.position_reference_velocity
    mask = 0b111111000000 & ~(1 << 9) & ~(1 << 10)      # position, velocity and yaw
    return mod.MAVLink_position_target_local_ned_message(v.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                         x, -y, -z, vx, -vy, -vz, 0, 0, 0, -psi, 0)


_EST_FLAGS = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
              | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS
              | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS)


def estimator_status(v, mod):
    """A healthy estimator; the accuracies are the configured measurement noise (1 sigma)."""
    sigma = v.cfg.conditions.noise.position_sigma
    return mod.MAVLink_estimator_status_message(v.t_us, _EST_FLAGS, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, sigma, sigma)


def servo_output_raw(v, mod):
    """The motor commands as PWM, 1000 us at 0 to 2000 us at full (:meth:`Vehicle.motor_outputs`: on eq. (2) the
    rotor voltages over the profile's highest voltage, twice the hover voltage on a profile without limits)."""
    out = v.motor_outputs()
    pwm = [int(round(1000 + 1000 * u)) for u in out] if v.armed else [900] * len(out)
    pwm = (pwm + [0] * 16)[:16]
    return mod.MAVLink_servo_output_raw_message(v.t_us & 0xFFFFFFFF, 0, *pwm)


def mission_current(v, mod):
    return v.missions.current_message(v.mission_state())


def protocol_version(v, mod):
    return mod.MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)


def _ned_to_body(q, vn, ve, vd):
    return frames.quaternion_rotate_inverse(q, (vn, ve, vd))


BUILDERS = {
    "HEARTBEAT": heartbeat, "SYS_STATUS": sys_status, "EXTENDED_SYS_STATE": extended_sys_state,
    "ODOMETRY": odometry, "ATTITUDE": attitude, "ATTITUDE_QUATERNION": attitude_quaternion,
    "ATTITUDE_TARGET": attitude_target, "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int, "HOME_POSITION": home_position, "BATTERY_STATUS": battery_status,
    "SIM_STATE": sim_state, "ADRC_ESO_STATE": adrc_eso_state, "AUTOPILOT_VERSION": autopilot_version,
    "PROTOCOL_VERSION": protocol_version, "GPS_RAW_INT": gps_raw_int, "SYSTEM_TIME": system_time,
    "VFR_HUD": vfr_hud, "ALTITUDE": altitude, "MISSION_CURRENT": mission_current,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned, "ESTIMATOR_STATUS": estimator_status,
    "SERVO_OUTPUT_RAW": servo_output_raw,
}

# Streams packed straight to a frame (name -> fn(vehicle, link's MAVLink) -> bytes): the per-period ones.
FRAME_BUILDERS = {"ODOMETRY": odometry_frame}

# Message id of each message the vehicle builds (the dialect's MAVLINK_MSG_ID_*; ADRC_ESO_STATE is the project's).
_DIALECT = dialect.load()
MESSAGE_IDS = {name: getattr(_DIALECT, f"MAVLINK_MSG_ID_{name}") for name in BUILDERS}
MESSAGE_NAMES = {i: name for name, i in MESSAGE_IDS.items()}
