# The controller design for PX4's x500 (vehicle profile "x500"): the position loop of all three laws designed
# against PX4's own inner loops on the airframe, on the same templates, in four steps and one setting:
#   adrc-sitl tune auto --loop position --spec x500 --airframe x500 --inner-loop px4 \
#       --params companion/airframes/realistic.yaml --out x500.yaml                           # ADRC-GPC
#   adrc-sitl tune auto --loop position --law adrc --spec x500 --airframe x500 --inner-loop px4 \
#       --params x500.yaml --out x500.yaml                                                    # ADRC
#   adrc-sitl tune auto --loop position --law pid --spec x500 --airframe x500 --inner-loop px4 \
#       --params x500.yaml --out x500.yaml                                                    # PID
#   adrc-sitl tune auto --loop position --spec x500-wind --airframe x500 --inner-loop px4 \
#       --params x500.yaml --out x500.yaml                                                    # ADRC-GPC for wind
# and then gpc.constraints: qp (the tilt and thrust limits in GPC's own problem, not clipped after the law).
# (its position loop here, unchanged; tests/test_x500.py re-runs the four and compares).  The first step is the
# fastest step response; the fourth re-designs ADRC-GPC's ESO and GPC for the fastest observer the bounds allow
# (ADRC keeps the observer it was designed with, adrc.omega_o), which holds wind-hold where the first did not.
# The QFT templates are linear: with the limits clipped after the law, the fourth step's design diverged on 9 of
# 40 x500-step Monte Carlo draws (rotor time constants +-50 %) under wind-hold's 20 ms-late estimate, none with
# them in its QP (README, "Wind, drag and the disturbance estimate").  The attitude loop is PX4's (profile
# inner_loop: px4), so the file has none.
# adrc-sitl tune auto --loop position: objective speed, every QFT bound met (worst margin 0.136 dB, stability at 3.5 rad/s),
# predicted step IAE 0.3083 (base 0.4829), noise gain 130.3 (base 47.21).
# --spec x500-wind: objective disturbance, every QFT bound met (worst margin 0.172 dB, tracking at 0.01 rad/s),
# predicted step IAE 0.3363 (base 0.3083), noise gain 910.5 (base 130.3).
# --law adrc: MISSES the bounds, the closest candidates' fastest (150 candidates; no omega_c with any observer tried
#   meets them): |T|/W_s 2.108, |S|/delta2 0.546, max |pole| 0.99721, IAE 2.2388 (its ESO the loop's, written out)
# --law pid: meets robust stability (38) and the output disturbance bound (40) on every template (840 candidates)
#   xy: |T|/W_s 0.979, |S|/delta2 0.961, max |pole| 0.99978, IAE 12.5792
#   z: |T|/W_s 0.937, |S|/delta2 0.025, max |pole| 0.99584, IAE 0.1973
T: 0.005
position:
  eso:
    omega_o: 1.4649064308003426
    b0: 1.0
    discretization: zoh-current
  adrc:
    omega_c: 20.0
    omega_o: 1.0
  gpc:
    N: 100
    Nu: 1
    lam: 0.0001
    alpha: 0.0
    feedback: estimate
    constraints: qp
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
