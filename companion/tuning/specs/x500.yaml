# Tuning specifications for PX4's x500 (vehicle profile x500): the position loop designed against PX4's own
# inner loops (tune auto --airframe x500 --inner-loop px4: the tilt and thrust channels in the templates, the
# mass +-20 %).  Keys not given keep the paper's values (companion/tuning/spec.py).
#   adrc-sitl tune auto --loop position --spec x500 --airframe x500 --inner-loop px4 --out x500.yaml
position:
  eso: {m_p: 0.1}
  qft:
    # The paper's bounds up to 0.5 rad/s (PX4's attitude loop is about 5 rad/s: the position loop stays well
    # below it), robust stability up to 100 rad/s with the inner loop's lag in every template.
    frequencies: [0.01, 0.05, 0.1, 0.5]
    stability_frequencies: [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.5, 10.0, 12.0, 15.0, 20.0, 30.0, 50.0, 100.0]
    model: sampled
    template_omega_o: design
  # The step IAE is flat in alpha at this lambda (alpha 0.02 and 0.04 agree to 1e-9): IAEs equal to 6 decimals are
  # ties, ranked by their margins, so that the last bits of a machine's BLAS do not choose the design.
  search: {lam: [1.0e-4, 100.0], omega_o: 6, objective: speed, noise_gain: 1000.0, iae_digits: 3}
