# Section V-C, Table 4: circular trajectory tracking with the disturbances of Section V-B.
name: circle
description: "Unit circle about the origin from (1,1,1), psi_d = 1, with the Table 3 disturbances (Table 4)"
paper_table: 4
# Assumptions (the paper gives neither speed nor length): x_r = cos(t), y_r = sin(t)
# (1 rad/s, starting at (1, 0)), z_r = 0, over 10 s, the run length of the other two experiments.
duration: 10.0
reference: {kind: circle, position: [0.0, 0.0, 0.0], radius: 1.0, omega: 1.0, phase: 0.0, psi: 1.0}
inversion: paper
controllers: [pid, adrc, adrc-gpc]
control: {T: 0.005}
conditions:                 # the simulated vehicle's (sim_bridge VehicleConditions)
  physics_dt: 0.001
  seed: 1
  initial_position: [1.0, 1.0, 1.0]
  initial_attitude: [0.0, 0.0, 0.0]
  perturbation: {m: 0.1, kf: 0.1, Jx: 0.1, Jy: 0.1, Jz: 0.1, kc: 0.1}
  disturbance: {kind: paper}
  noise: {position_power: 5.0e-8, attitude_power: 1.0e-7}   # Table 3's (disturbance.yaml says how they are drawn)
