# Tuning specifications for the realistic airframe (vehicle profile "realistic"): Table 1's vehicle with rotor
# voltages 0..9.8 V (thrust up to 2 g; about 7.8 rad/s^2 of roll and pitch authority at hover, 0.3 rad/s^2 of
# yaw), a 0.2 rad tilt limit in the missions and Table 3's measurement noise.  Keys not given keep the paper's
# values (companion/tuning/spec.py).  The inner loop is designed first, then the outer one against it:
#   adrc-sitl tune auto --loop attitude --spec realistic --out attitude.yaml
#   adrc-sitl tune auto --loop position --spec realistic --params attitude.yaml --out realistic.yaml
# which writes companion/airframes/realistic.yaml as shipped (tests/test_airframes.py checks it).
attitude:
  qft:
    # The paper's position specifications time-scaled by k = 3 (the paper's attitude default is k = 5; an
    # actuator-limited attitude loop cannot be five times faster than a useful position loop), the output and
    # input disturbance bounds checked up to 15 rad/s (above the loop's bandwidth |S| > 1 is unavoidable:
    # the time-scaled delta2 asks |S| <= 0.995 at 60 rad/s), robust stability up to pi/T.
    frequencies: [0.03, 0.15, 0.3, 1.5, 3.0, 15.0]
    stability_frequencies: [6.0, 10.5, 21.0, 30.0, 60.0, 150.0, 200.0, 300.0, 450.0, 600.0]
    delta2: {num: [1.0, 0.0], den: [1.0, 6.0]}
    delta3: {num: [0.1111111111111111, 0.0], den: [1.0, 0.3]}
    tracking: false
    model: sampled
    # 6 of the 7.8 rad/s^2 keeps headroom for the collective thrust.  The attitude reference is at most the
    # 0.2 rad tilt limit and, coming from a position loop a third as fast, rolls off above 3 rad/s.
    actuator: {u_max: 6.0, reference: {num: [0.6], den: [1.0, 3.0]}}
  search:
    lam: [1.0e-8, 1.0]
    objective: speed
    # Attitude noise (Table 3: 4.5 mrad) -> torque: the paper's design has 6.9e4; no design meeting the bounds
    # above goes below about 4000 at omega_o >= 37.5 (eq. (36)).
    noise_gain: 4500.0
position:
  # Estimation accuracy 0.1 dB instead of 0.01 (eq. (36)): it lets the ESO be as slow as the loop the cascade
  # allows (omega_o >= 2.3 instead of 23.4; the upper end, eq. (37), is the paper's).
  eso: {m_p: 0.1}
  qft:
    # The paper's bounds up to 1 rad/s (the loop must be about 3x slower than the attitude loop's 20 rad/s
    # crossover, so the paper's 5-20 rad/s disturbance bounds are out of reach), robust stability up to 200.
    frequencies: [0.01, 0.05, 0.1, 0.5, 1.0]
    stability_frequencies: [2.0, 3.5, 7.0, 20.0, 50.0, 100.0, 200.0]
    model: sampled
    template_omega_o: design
  search: {lam: [1.0e-4, 10.0], omega_o: 6, objective: speed}
cascade:
  ratio: 3.0             # attitude crossover >= 3 x position crossover (worst cases over the templates)
  # Position noise -> attitude command, per frequency: Table 3's 3.2 mm of position noise gives at most
  # about 3 rad/s^2 at any one frequency (the paper's pair: 2.2e6 (rad/s^2)/m, 7000 rad/s^2).
  noise_command: 1000.0
