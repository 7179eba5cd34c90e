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
  disturbance: {kind: none}
  # What the vehicle publishes (ODOMETRY, the ground station's streams) is an estimator's output as PX4's EKF2
  # gives it (sim_bridge/estimator.py): its output predictor propagates the IMU from the fusion horizon and pulls
  # the result toward the fused state through complementary filters of EKF2_TAU_VEL = EKF2_TAU_POS = 0.25 s, so
  # the error reaching a controller is colored by 0.25 s.  Its size is the IMU's integrated over that time
  # constant at EKF2's noise defaults and update period (EKF2_ACC_NOISE 0.35 m/s^2, EKF2_GYR_NOISE 0.015 rad/s,
  # EKF2_PREDICT_US 10 ms): velocity 0.35 sqrt(0.01 * 0.25 / 2) = 0.012 m/s, position 0.012 * 0.25 / sqrt(2) =
  # 0.002 m, attitude 0.015 sqrt(0.01 * 0.25 / 2) = 0.5 mrad.  The delay compensation (EKF2_*_DELAY) leaves the
  # link: 20 ms from the flight controller to a companion.  The slow error of GNSS aiding (position_drift) is off:
  # the vehicle follows its estimate, and the missions judge the flight on it.
  estimator: {latency: 0.02, noise_time: 0.25, position_noise: 0.002, velocity_noise: 0.012, attitude_noise: 0.0005}
params:
  # MPC_THR_HOVER: derived from the airframe when not given (the command at which the rotors carry its weight)
  MPC_THR_MAX: 1.0
  MPC_TILTMAX_AIR: 35.0
  MPC_ACC_HOR: 3.0
  MPC_YAWRAUTO_MAX: 45.0
  MPC_YAWRAUTO_ACC: 20.0
