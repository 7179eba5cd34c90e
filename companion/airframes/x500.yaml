# The controller design for PX4's x500 (vehicle profile "x500"), the position loop designed against PX4's own
# inner loops on the airframe:
#   adrc-sitl tune auto --loop position --spec x500 --airframe x500 --inner-loop px4 \
#       --params companion/airframes/realistic.yaml --out x500.yaml
# (its position loop here, unchanged; tests/test_x500.py re-runs it and compares).  The attitude loop is PX4's
# (profile inner_loop: px4), so the file has none.  ADRC's omega_c and PID's gains are not designed here
# (tune auto --law adrc|pid designs them on the same templates; this file keeps omega_c 2.8 and the paper's PID,
# with which the missions and the drawn vehicles were measured: README, "PX4's x500").
# adrc-sitl tune auto --loop position: objective speed, every QFT bound met (worst margin 0.136 dB, stability at 3.5 rad/s),
# predicted step IAE 0.3083 (base 0.4829), noise gain 130.3 (base 47.21).
T: 0.005
position:
  eso:
    omega_o: 1.0
    b0: 1.0
    discretization: zoh-current
  adrc:
    omega_c: 2.8
  gpc:
    N: 100
    Nu: 5
    lam: 0.0001
    alpha: 0.44
    feedback: estimate
    constraints: none
    solver: active-set
    du_max: null
  pid:
    x:
      kp: 6.0
      ki: 0.0
      kd: 4.0
    y:
      kp: 6.0
      ki: 0.0
      kd: 4.0
    z:
      kp: 4.0
      ki: 0.5
      kd: 4.0
  tilt_filter: 0.0
