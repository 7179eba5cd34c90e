# A 2 m square on PX4's x500 with PX4's own inner loops (profile x500): take off, four legs at 0.5 m/s with a
# hold at each corner, a yaw turn, land.  The airframe's limits and design apply (companion/airframes).
name: x500-square
description: "x500 with PX4's inner loops: take off to 2 m, 2 m square at 0.5 m/s, yaw turn, land"
profile: x500
controller: adrc-gpc
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 1.0}
  # Each hold ends still: over its last 3 s, within 5 cm and 0.05 rad, tilt peak to peak below 0.02 rad.
  - {type: waypoints, points: [[2.0, 0.0, 2.0], [2.0, 2.0, 2.0], [0.0, 2.0, 2.0], [0.0, 0.0, 2.0]], speed: 0.5,
     dwell: 8.0, accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: yaw, psi: 1.0, rate: 0.5, duration: 8.0, accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
