# The paper's disturbance experiment (Table 3) on the realistic airframe: on the ground at the origin, take off to
# 2 m, fly the experiment from there (its reference shifted so that its initial pose is the hover point), land.
# The vehicle flies in the experiment's noise, perturbation and disturbance, from its own ground start.
name: realistic-disturbance
description: "Paper disturbance experiment (Table 3) after a take-off, on the realistic airframe"
experiment: disturbance
profile: realistic
controller: adrc-gpc
limits: {thrust: [0.0, 0.8], tilt_max: 0.2}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: experiment, relative: true}
  - {type: land, speed: 0.5, timeout: 10.0}
