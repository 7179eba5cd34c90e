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
  # What the companion reads is an estimator's output as PX4's EKF2 gives it (sim_bridge/estimator.py): its
  # output predictor propagates the IMU from the fusion horizon and pulls the result toward the fused state
  # through complementary filters of EKF2_TAU_VEL = EKF2_TAU_POS = 0.25 s, so the error reaching a controller is
  # colored by 0.25 s (noise_time).  Its size is the IMU's integrated over that time constant at EKF2's noise
  # defaults and update period (EKF2_ACC_NOISE 0.35 m/s^2, EKF2_GYR_NOISE 0.015 rad/s, EKF2_PREDICT_US 10 ms):
  # velocity 0.35 sqrt(0.01 * 0.25 / 2) = 0.012 m/s, position 0.012 * 0.25 / sqrt(2) = 0.002 m, attitude
  # 0.015 sqrt(0.01 * 0.25 / 2) = 0.5 mrad.  The delay compensation (EKF2_*_DELAY) leaves the link to the
  # companion: 20 ms.  The slow error of GNSS aiding (position_drift) is left out: the vehicle follows its
  # estimate, and the mission is judged on it.
  estimator: {latency: 0.02, noise_time: 0.25, position_noise: 0.002, velocity_noise: 0.012, attitude_noise: 0.0005,
              seed: 1}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: hold, duration: 30.0,
     accept: {max_error: 1.0, settle_error: null, settle_yaw: 0.1, tilt_pp: null, track_p95: 0.10, window: 15.0}}
  - {type: land, speed: 0.5, timeout: 10.0}
