# The controller design for PX4's x500 (vehicle profile "x500"): the position loop of all three laws designed
# against PX4's own inner loops on the airframe, on the same templates, in three steps:
#   adrc-sitl tune auto --loop position --spec x500 --airframe x500 --inner-loop px4 \
#       --params companion/airframes/realistic.yaml --out x500.yaml                           # ADRC-GPC
#   adrc-sitl tune auto --loop position --law adrc --spec x500 --airframe x500 --inner-loop px4 \
#       --params x500.yaml --out x500.yaml                                                    # ADRC
#   adrc-sitl tune auto --loop position --law pid --spec x500 --airframe x500 --inner-loop px4 \
#       --params x500.yaml --out x500.yaml                                                    # PID
# (its position loop here, unchanged; tests/test_x500.py re-runs the three and compares).  The attitude loop is
# PX4's (profile inner_loop: px4), so the file has none.
# adrc-sitl tune auto --loop position: objective speed, every QFT bound met (worst margin 0.136 dB, stability at 3.5 rad/s),
# predicted step IAE 0.3083 (base 0.4829), noise gain 130.3 (base 47.21).
# --law adrc: MISSES the bounds, the closest candidates' fastest (150 candidates; no omega_c with any observer tried
#   meets them): |T|/W_s 2.108, |S|/delta2 0.546, max |pole| 0.99721, IAE 2.2388 (its ESO the loop's, written out)
# --law pid: meets robust stability (38) and the output disturbance bound (40) on every template (840 candidates)
#   xy: |T|/W_s 0.979, |S|/delta2 0.961, max |pole| 0.99978, IAE 12.5792
#   z: |T|/W_s 0.937, |S|/delta2 0.025, max |pole| 0.99584, IAE 0.1973
T: 0.005
position:
  eso:
    omega_o: 1.0
    b0: 1.0
    discretization: zoh-current
  adrc:
    omega_c: 20.0
    omega_o: 1.0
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
      kp: 0.399052462993776
      ki: 0.012604191641864878
      kd: 2.526823976437697
    y:
      kp: 0.399052462993776
      ki: 0.012604191641864878
      kd: 2.526823976437697
    z:
      kp: 20.0
      ki: 13.416407864998739
      kd: 12.521980673998822
  tilt_filter: 0.0
