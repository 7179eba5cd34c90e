# Section V-A, Table 2: set-point tracking under ideal conditions.
name: setpoint
description: "Set-point tracking (1,1,1) -> (0,0,0), psi_d = 1, ideal conditions (Table 2)"
paper_table: 2
duration: 10.0          # assumption: the paper's figures span 10 s
reference: {kind: step, position: [0.0, 0.0, 0.0], psi: 1.0}
inversion: paper        # eq. (6) as printed
# readings: {pid: printed, angles: desired}   # the defaults; pid: pz40 flies P_z = 40, angles: measured
#   (or measured-bounded) evaluates eq. (4) at the measured roll and pitch (README, "Where we differ")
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
