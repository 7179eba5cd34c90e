# The paper's conditions (Section V): eq. (1)-(2) as written.
name: paper
profile:
  reverse_thrust: true      # thrust -1..1 on the wire
  voltage_limits: null      # no actuator limits
  tilt_max: null            # no tilt limit
  ground: false             # no ground plane
  freeze_disarmed: true     # physics held at the initial state until armed
conditions:
  initial_position: [1.0, 1.0, 1.0]   # paper frame (x North, y West, z Up), the set-point experiment's start
  initial_attitude: [0.0, 0.0, 0.0]
  noise: {position_power: 0.0, attitude_power: 0.0}
  disturbance: {kind: none}
params:
  MPC_THR_HOVER: 0.05       # U1_max = g / 0.05 = 196 m/s^2: the paper's runs need |U1| up to about 130
