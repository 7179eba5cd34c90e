# Path tracking on the realistic airframe: take off to 2 m, a 1 m circle at 1 rad/s through the take-off point
# (three laps, judged on the last), then a figure eight of 1 m at 0.5 rad/s through the same point (two eights,
# judged on the last), land.  Each judged path runs on, unjudged, before it turns: the circle one more lap, the
# eight half of one.  So its last full lap is flown as a path is, not as the approach to a corner (the circle's
# turn into the eight, the eight's stop), which no vehicle follows exactly and a law that sees it coming starts
# cutting early.  The paths are known ahead: ADRC-GPC previews them (gpc.preview), ADRC and PID feed their rate and
# acceleration forward (position.feedforward); without either every law lags the circle by 0.16-0.58 m (README,
# "Tracking a known reference").  The same paths on PX4's x500: x500-circle-track.
name: circle-track
description: "1 m circle at 1 rad/s and a figure eight after a take-off, realistic airframe; tracking judged on the last lap"
profile: realistic
controller: adrc-gpc
segments:
  - {type: takeoff, altitude: 2.0, speed: 1.0, settle: 2.0}
  - {type: hold, duration: 3.0}
  - {type: circle, center: [-1.0, 0.0, 2.0], radius: 1.0, omega: 1.0, duration: 18.84955592153876,
     accept: {track_error: 0.10, window: 6.283185307179586}}
  - {type: circle, center: [-1.0, 0.0, 2.0], radius: 1.0, omega: 1.0, duration: 6.283185307179586}
  - {type: figure8, center: [0.0, 0.0, 2.0], radius: 1.0, omega: 0.5, duration: 25.132741228718345,
     accept: {track_error: 0.05, window: 12.566370614359172}}
  - {type: figure8, center: [0.0, 0.0, 2.0], radius: 1.0, omega: 0.5, duration: 6.283185307179586}
  - {type: land, speed: 0.5, timeout: 10.0}
