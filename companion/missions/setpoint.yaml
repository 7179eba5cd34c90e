# Section V-A, Table 2, flown offboard over MAVLink. The vehicle conditions (initial state,
# noise, perturbation, disturbance) and the controller parameters come from
# companion/experiments/setpoint.yaml.
name: setpoint
description: "Paper set-point experiment (Table 2) over MAVLink: (1,1,1) -> (0,0,0), psi_d = 1"
experiment: setpoint
profile: paper
controller: adrc-gpc
limits: null            # the paper's unlimited loop, eq. (4)-(6) as the experiment says
segments:
  - {type: experiment}  # the experiment's reference over its duration (the IAE window of eq. (49))
