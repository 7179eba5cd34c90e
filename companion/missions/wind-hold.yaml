# A hover in turbulence on PX4's x500 with PX4's own inner loops: take off to 2 m, hold for 30 s in a 5 m/s wind
# from the west with moderate Dryden turbulence (MIL-F-8785C low altitude, sigma_u 3.0 m/s, sigma_w 1.5 m/s at
# 6 m; sim_bridge/wind.py), its estimate late and noisy, judged on the 95th percentile of the position error over
# the last 15 s (half the hold), land.  The wind reaches the vehicle through its rotor drag
# (companion/frames/x500.yaml, rotor_drag).
name: wind-hold
description: "Hover 30 s in 5 m/s wind with moderate Dryden turbulence, x500"
profile: x500
controller: adrc-gpc
conditions:
  wind: {speed: 5.0, direction: 270.0, turbulence: moderate, seed: 1}
  # What the companion reads is the profile's EKF2-like estimate (sim_bridge/estimator.py), 20 ms late: the link
  # to the companion (EKF2 compensates its own fusion delays, EKF2_*_DELAY).
  estimator: {latency: 0.02}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: hold, duration: 30.0,
     accept: {max_error: 1.0, settle_error: null, settle_yaw: 0.1, tilt_pp: null, track_p95: 0.10, window: 15.0}}
  - {type: land, speed: 0.5, timeout: 10.0}
