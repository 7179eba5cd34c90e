# A vehicle with the limits of a real multicopter (docs/architecture.md, "Vehicle profiles").
name: realistic
profile:
  reverse_thrust: false     # thrust 0..1
  voltage_limits: [0.0, 9.8]  # eq. (2) rotor voltages; 9.8 V per rotor = full thrust = 2 g (hover 4.9 V)
  tilt_max: 0.6             # rad, roll/pitch set-point limit
  ground: true              # ground plane at z = 0, landed state, auto-disarm
  freeze_disarmed: false
  position_preview: true    # velocity / trajectory set-points previewed by the built-in GPC (0.24 m behind without)
conditions:
  initial_position: [0.0, 0.0, 0.0]   # on the ground at the local origin
  initial_attitude: [0.0, 0.0, 0.0]
  noise: {position_power: 0.0, attitude_power: 0.0}
  # What ODOMETRY and the GCS streams carry: EKF2's output as it reaches a controller, its errors colored by
  # EKF2_TAU_POS / _VEL and sized from EKF2's IMU noise defaults (sim_bridge/estimator.py gives the derivation).
  estimator: {noise_time: 0.25, position_noise: 0.002, velocity_noise: 0.012, attitude_noise: 0.0005, seed: 1}
  disturbance: {kind: none}
params:
  MPC_THR_HOVER: 0.5        # hover thrust: U1_max = g / 0.5 = 2 g, consistent with voltage_limits
  # The controllers are the airframe's design (companion/airframes/realistic.yaml, from tune auto); a
  # vehicle config can give its own attitude loop under ``attitude`` (partial, over that design).
