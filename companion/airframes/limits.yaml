# What each airframe allows the position loop, applied to every mission of its profile that has no ``limits``
# block (a mission's own ``limits`` replaces it; ``limits: null`` is the paper's unlimited loop).  The keys are a
# mission's ``limits`` (companion/mission.py, Limits): normalized thrust range, tilt limit, yaw set-point shaping.
realistic:
  # Table 1's airframe has little angular authority (about 8 rad/s^2 in pitch, 0.3 rad/s^2 in yaw): thrust
  # headroom for the attitude loop, a small tilt, and a yaw set-point the rotors can turn.
  thrust: [0.0, 0.8]
  tilt_max: 0.2
  yaw_rate: 0.5
  yaw_accel: 0.1
x500:
  # PX4's x500: thrust from MPC_THR_MIN (0.12, no commanded free fall) to 0.9 (headroom for the rate loop's
  # torques; hover is 0.73), tilt up to 0.5 rad, yaw at 1 rad/s and 2 rad/s^2 (its yaw loop is PX4's, 2.8 1/s).
  # The reference moves at most 2 m/s and 2 m/s^2 per axis (as PX4 smooths its own set-points): a raw 1 m
  # step asks for the whole tilt range at once, and a light vehicle (-20 % mass) then orbits its target.
  thrust: [0.12, 0.9]
  tilt_max: 0.5
  speed: 2.0
  accel: 2.0
  yaw_rate: 1.0
  yaw_accel: 2.0
