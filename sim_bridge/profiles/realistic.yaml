# A vehicle with the limits of a real multicopter (docs/architecture.md, "Vehicle profiles").
name: realistic
profile:
  reverse_thrust: false     # thrust 0..1
  voltage_limits: [0.0, 9.8]  # eq. (2) rotor voltages; 9.8 V per rotor = full thrust = 2 g (hover 4.9 V)
  tilt_max: 0.6             # rad, roll/pitch set-point limit
  ground: true              # ground plane at z = 0, landed state, auto-disarm
  freeze_disarmed: false
conditions:
  initial_position: [0.0, 0.0, 0.0]   # on the ground at the local origin
  initial_attitude: [0.0, 0.0, 0.0]
  noise: {position_power: 0.0, attitude_power: 0.0}
  disturbance: {kind: none}
params:
  MPC_THR_HOVER: 0.5        # hover thrust: U1_max = g / 0.5 = 2 g, consistent with voltage_limits
  # The attitude loop keeps the paper's parameters (ADRC-GPC, ATT_GPC_LAM 1e-9; a vehicle config can
  # give its airframe another one under the key ``attitude``, e.g. attitude: {gpc: {lam: 1.0e-4}}).  Against these voltage
  # limits (about 7.8 rad/s^2 of roll authority at hover) they saturate on any step: measured in this
  # profile, a 0.1 rad roll step overshoots to 0.18 rad and settles in 1.2 s, a 0.3 rad step limit-cycles
  # and loses 2 m of altitude.  ATT_GPC_LAM: 1.0e-4 gives 0.31 rad peak, settled in 0.6 s, no height loss.
