# The paper's vehicle: eq. (1)-(2) with Table 1's values (m, kf, J) and the k_a the project assumes (not in
# Table 1: hover at 4.9 V per rotor).  The paper and realistic profiles fly it (sim_bridge/dynamics.py).
name: paper
description: "The paper's quadrotor, eq. (1)-(2), Table 1"
model: eq2
mass: 2.0
inertia: [1.25, 1.25, 2.5]
air_resistance: 0.012
lift_per_volt: 1.0
torque_per_volt: 0.035
arm: 0.35
