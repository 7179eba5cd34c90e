# The paper's hard set-point (1 m in x, y and z plus 1 rad of yaw at once) flown on PX4's x500 with PX4's own
# inner loops (profile x500): take off to 2 m, hold, step, hold, land.  The airframe's limits
# (companion/airframes/limits.yaml) apply; the design is companion/airframes/x500.yaml.
name: x500-step
description: "x500 with PX4's inner loops: take off to 2 m, step 1 m in x, y, z and 1 rad in yaw, hold, land"
profile: x500
controller: adrc-gpc
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 3.0}
  # Over the last 3 s of the hold: within 5 cm and 0.05 rad, tilt peak to peak below 0.02 rad.
  - {type: step, position: [1.0, 1.0, 3.0], psi: 1.0, duration: 20.0,
     accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  # A 1 m descent: the thrust never below the floor (MPC_THR_MIN), no commanded free fall.
  - {type: step, position: [1.0, 1.0, 2.0], psi: 1.0, duration: 15.0,
     accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
