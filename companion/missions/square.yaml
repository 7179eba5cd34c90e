# A realistic flight: on the ground at the origin, take off, fly a 2 m square at 1 m/s,
# turn, land. Paper frame: x North, y West, z Up (m); psi about z Up (rad).
name: square
description: "Realistic profile: take off to 2 m, 2 m square at 1 m/s, yaw 90 deg, land"
profile: realistic
controller: adrc-gpc
limits: {thrust: [0.0, 1.0], tilt_max: 0.6}   # what the realistic vehicle allows (DESIGN.md section 6)
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: waypoints, points: [[2.0, 0.0, 2.0], [2.0, 2.0, 2.0], [0.0, 2.0, 2.0], [0.0, 0.0, 2.0]], speed: 1.0, dwell: 2.0}
  - {type: yaw, psi: 1.5708, duration: 3.0}
  - {type: land, speed: 0.5, timeout: 10.0}
