# PX4's Holybro X500 as PX4's Gazebo simulation flies it: the airframe companion/frames/x500.yaml (rigid body,
# first-order rotors), PX4's own inner loops (mc_att_control's attitude P, mc_rate_control's rate PID with its
# gyro filters, the control allocator) at 1 kHz, with PX4's MC_* defaults on the parameter protocol.
name: x500
profile:
  reverse_thrust: false     # thrust 0..1
  voltage_limits: null
  tilt_max: null            # PX4 does not limit an offboard attitude set-point
  ground: true
  freeze_disarmed: false
  airframe: x500
  inner_loop: px4
  inner_loop_rate: 1000.0
  position_preview: true    # velocity / trajectory set-points previewed by the built-in GPC (0.16 m behind without)
conditions:
  initial_position: [0.0, 0.0, 0.0]
  initial_attitude: [0.0, 0.0, 0.0]
  noise: {position_power: 0.0, attitude_power: 0.0}
  # What ODOMETRY and the GCS streams carry: EKF2's output as it reaches a controller, its errors colored by
  # EKF2_TAU_POS / _VEL and sized from EKF2's IMU noise defaults (sim_bridge/estimator.py gives the derivation).
  estimator: {noise_time: 0.25, position_noise: 0.002, velocity_noise: 0.012, attitude_noise: 0.0005, seed: 1}
  disturbance: {kind: none}
params:
  # MPC_THR_HOVER: derived from the airframe when not given (the command at which the rotors carry its weight)
  MPC_THR_MAX: 1.0
  MPC_TILTMAX_AIR: 35.0
  MPC_ACC_HOR: 3.0
  MPC_JERK_MAX: 8.0         # PX4's default
  MPC_YAWRAUTO_MAX: 45.0
  MPC_YAWRAUTO_ACC: 20.0
