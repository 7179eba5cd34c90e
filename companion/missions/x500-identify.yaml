# An identification flight on PX4's x500 (profile x500): take off to 2 m, hold while a multisine excites roll,
# pitch and thrust (0.05 rad, 0.5 m/s^2, 0.8-15 rad/s), land.  Then
#   adrc-sitl identify runs/<this run> --out x500-model.yaml
#   adrc-sitl tune auto --loop position --spec x500 --airframe x500 --inner-loop x500-model.yaml --out design.yaml
name: x500-identify
description: "x500 with PX4's inner loops: take off, excite roll, pitch and thrust in hover, land"
profile: x500
controller: adrc-gpc
conditions:
  # Identified on the state as it is, not on the profile's EKF2-like estimate: at this excitation the estimate's
  # errors (colored by 0.25 s, so inside the identified band) take the fits' worst gain error from 0.2-0.4 dB to
  # 1.1-4.2 dB and read the thrust channel's rotor lag as a delay (README, "What the vehicle publishes").
  estimator: {noise_time: 0.0, position_noise: 0.0, velocity_noise: 0.0, attitude_noise: 0.0}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: excite, duration: 43.0, settle: 3.0, axes: [roll, pitch, thrust], amplitude: 0.05, thrust_amplitude: 0.5,
     band: [0.8, 15.0], lines: 36}
  - {type: land, speed: 0.5, timeout: 10.0}
