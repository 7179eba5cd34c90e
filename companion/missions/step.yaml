# The hard set-point of the paper (1 m in x, y and z plus 1 rad of yaw at once, Table 2's step) flown in the
# air on the realistic airframe: take off to 2 m, hold, step, hold, land.  The position reference is not shaped;
# the companion limits the yaw set-point to what the rotors can turn (yaw_rate, yaw_accel).
name: step
description: "Realistic profile: take off to 2 m, step 1 m in x, y, z and 1 rad in yaw, hold, land"
profile: realistic
controller: adrc-gpc
limits: {thrust: [0.0, 0.8], tilt_max: 0.2, yaw_rate: 0.5, yaw_accel: 0.1}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 3.0}
  # Over the last 3 s of the hold: within 5 cm and 0.05 rad, tilt peak to peak below 0.02 rad.
  - {type: step, position: [1.0, 1.0, 3.0], psi: 1.0, duration: 20.0,
     accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
