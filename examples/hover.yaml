# An example mission for the example test beside it (examples/test_hover_mission.py): on the realistic airframe,
# take off to 1.5 m, hold 6 s, land.  The hold's acceptance: over its last 3 s within 5 cm and 0.05 rad of the
# set-point, tilt peak to peak below 0.02 rad.
name: hover
description: "Example: take off to 1.5 m, hold 6 s, land"
profile: realistic
controller: adrc-gpc
limits: {thrust: [0.0, 0.8], tilt_max: 0.2}
segments:
  - {type: takeoff, altitude: 1.5, speed: 1.0, settle: 1.0}
  - {type: hold, duration: 6.0, accept: {settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
