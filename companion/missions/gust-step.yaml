# A step through a gust on PX4's x500: take off to 2 m, then 1 m north with a 20 s hold; 10 s after the vehicle
# starts (about 4 s into the step) a 1-cosine gust of 5 m/s from the east blows across it for 3 s
# (sim_bridge/wind.py; it reaches the vehicle through its rotor drag).  Judged as every step: its error within
# 5 cm, yaw within 0.05 rad and tilt peak to peak within 0.02 rad over the last 3 s (the gust pushed back), never
# more than 1.5 m off (the 1 m step and what the gust adds).
name: gust-step
description: "1 m step with a 5 m/s 1-cosine gust across it, x500"
profile: x500
controller: adrc-gpc
conditions:
  wind: {gust: {amplitude: 5.0, direction: 90.0, start: 10.0, duration: 3.0}}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: step, position: [1.0, 0.0, 2.0], duration: 20.0,
     accept: {max_error: 1.5, settle_error: 0.05, settle_yaw: 0.05, tilt_pp: 0.02}}
  - {type: land, speed: 0.5, timeout: 10.0}
