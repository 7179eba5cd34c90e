# Section V-C, Table 4, flown offboard over MAVLink. The vehicle conditions and the circle
# reference come from companion/experiments/circle.yaml.
name: circle
description: "Paper circular-trajectory experiment (Table 4) over MAVLink"
experiment: circle
profile: paper
controller: adrc-gpc
limits: null
segments:
  - {type: experiment}
