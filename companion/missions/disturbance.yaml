# Section V-B, Table 3, flown offboard over MAVLink. The vehicle conditions (+10 % parameters,
# measurement noise, eq. (50) disturbances) come from companion/experiments/disturbance.yaml.
name: disturbance
description: "Paper disturbance-rejection experiment (Table 3) over MAVLink"
experiment: disturbance
profile: paper
controller: adrc-gpc
limits: null
segments:
  - {type: experiment}
