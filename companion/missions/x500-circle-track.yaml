# Path tracking on PX4's x500 with PX4's inner loops: circle-track's paths (a 1 m circle at 1 rad/s, three laps,
# judged on the last, then one more lap unjudged; a figure eight of 1 m at 0.5 rad/s, two eights, judged on the
# last, then half of one unjudged) after a take-off to 2 m.  The airframe's limits without its reference shaping
# (speed 2 m/s, accel 2 m/s^2): a path known ahead is followed as it is, so ADRC-GPC previews it (gpc.preview)
# and ADRC and PID feed its rate and acceleration forward (position.feedforward) (README, "Tracking a known
# reference").  Three laps of the circle, judged on the third: the x500's PID design is still 0.17 m off the
# path in its second.
name: x500-circle-track
description: "1 m circle at 1 rad/s and a figure eight after a take-off, PX4's x500; tracking judged on the last lap"
profile: x500
controller: adrc-gpc
limits: {thrust: [0.12, 0.9], tilt_max: 0.5, yaw_rate: 1.0, yaw_accel: 2.0}
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: hold, duration: 3.0}
  - {type: circle, center: [-1.0, 0.0, 2.0], radius: 1.0, omega: 1.0, duration: 18.84955592153876,
     accept: {track_error: 0.10, window: 6.283185307179586}}
  - {type: circle, center: [-1.0, 0.0, 2.0], radius: 1.0, omega: 1.0, duration: 6.283185307179586}
  - {type: figure8, center: [0.0, 0.0, 2.0], radius: 1.0, omega: 0.5, duration: 25.132741228718345,
     accept: {track_error: 0.08, window: 12.566370614359172}}
  - {type: figure8, center: [0.0, 0.0, 2.0], radius: 1.0, omega: 0.5, duration: 6.283185307179586}
  - {type: land, speed: 0.5, timeout: 10.0}
