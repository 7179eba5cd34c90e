# The controller design for the realistic airframe (vehicle profile "realistic"): the output of
#   adrc-sitl tune auto --loop attitude --spec realistic --out attitude.yaml
#   adrc-sitl tune auto --loop position --spec realistic --params attitude.yaml --out position.yaml
# (the two files' loops here, unchanged; tests/test_airframes.py re-runs both and compares), checked by
#   adrc-sitl tune qft --loop attitude|position --spec realistic --params companion/airframes/realistic.yaml
# Attitude: adrc-sitl tune auto --loop attitude: objective speed, every QFT bound met (worst margin 0.001 dB, stability at 10.5 rad/s),
#   predicted step IAE 0.1716 (base 0.0134), noise gain 4494 (base 6.9e+04).
# Position: adrc-sitl tune auto --loop position: objective speed, every QFT bound met (worst margin 0.000 dB, stability at 3.5 rad/s),
#   predicted step IAE 0.4835 (base 0.4397), noise gain 47.21 (base 834.1).
# Flown by every mission whose profile is realistic (a mission's control: and --params apply over it).
T: 0.005
attitude:
  eso:
    omega_o: 37.5
    b0: 1.0
    discretization: zoh-current
  adrc:
    omega_c: 80.0
  gpc:
    N: 1000
    Nu: 50
    lam: 2.1033748010870305e-05
    alpha: 0.9596874999999999
    feedback: estimate
    constraints: none
    solver: active-set
    du_max: null
  pid:
    phi:
      kp: 150.0
      ki: 200.0
      kd: 30.0
    theta:
      kp: 150.0
      ki: 200.0
      kd: 20.0
    psi:
      kp: 150.0
      ki: 200.0
      kd: 20.0
position:
  eso:
    omega_o: 2.3315741208960192
    b0: 1.0
    discretization: zoh-current
  adrc:
    omega_c: 2.8
  gpc:
    N: 400
    Nu: 40
    lam: 0.004641588833612782
    alpha: 0.7925000000000001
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
