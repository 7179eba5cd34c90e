# A realistic flight: on the ground at the origin, take off, fly a 2 m square, turn, land.
# Paper frame: x North, y West, z Up (m); psi about z Up (rad).
name: square
description: "Realistic profile: take off to 2 m, 2 m square at 0.5 m/s, slow yaw turn, land"
profile: realistic
controller: adrc-gpc
# Saturation (docs/architecture.md, "Limits").  The realistic vehicle of Table 1 has little angular authority
# (rotor voltages 0..9.8 V, J = 1.25 kg m^2: about 8 rad/s^2 in pitch, 0.3 rad/s^2 in yaw), so the
# position loop keeps the tilt small and leaves thrust headroom for the attitude loop: at full
# collective thrust no rotor can speed up to make a torque.  The controllers are the airframe's design
# (companion/airframes/realistic.yaml); nothing here overrides them.
limits: {thrust: [0.0, 0.8], tilt_max: 0.2}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 1.0}
  # Each hold ends still: over its last 3 s, within 5 cm and 0.05 rad, tilt peak to peak below 0.02 rad.
  - {type: waypoints, points: [[2.0, 0.0, 2.0], [2.0, 2.0, 2.0], [0.0, 2.0, 2.0], [0.0, 0.0, 2.0]], speed: 0.5,
     dwell: 10.0, accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  # Yaw turns slowly: Table 1's torque coefficient gives about 0.3 rad/s^2 of yaw authority, and
  # the vehicle's mixer gives yaw only the rotor headroom roll, pitch and thrust leave.
  - {type: yaw, psi: 0.3, rate: 0.05, duration: 14.0, accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
