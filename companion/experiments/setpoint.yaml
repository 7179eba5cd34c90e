# Section V-A, Table 2: set-point tracking under ideal conditions.
name: setpoint
description: "Set-point tracking (1,1,1) -> (0,0,0), psi_d = 1, ideal conditions (Table 2)"
paper_table: 2
duration: 10.0          # assumption: the paper's figures span 10 s
reference: {kind: step, position: [0.0, 0.0, 0.0], psi: 1.0}
inversion: paper        # eq. (6) as printed
# readings: {pid: pz40, feedback: measurement, eso: euler, angles: desired}   # the defaults, the best fit to
#   Tables 2-4 (README, "Where we differ"); pid: printed flies P_z = 4, feedback: estimate feeds the GPC the
#   ESO's z1, eso: zoh-current the ZOH current observer, angles: measured (or measured-bounded) eq. (4) at the
#   measured roll and pitch
controllers: [pid, adrc, adrc-gpc]
control: {T: 0.005}     # the paper's parameters (Section V) are the defaults
conditions:                 # the simulated vehicle's (sim_bridge VehicleConditions)
  physics_dt: 0.001       # RK4 step; the paper does not give its solver
  seed: 1
  initial_position: [1.0, 1.0, 1.0]
  initial_attitude: [0.0, 0.0, 0.0]
  perturbation: {}        # none
  disturbance: {kind: none}
  noise: {position_power: 0.0, attitude_power: 0.0}
