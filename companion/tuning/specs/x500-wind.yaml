# The x500's specifications with the search for wind (the shipped x500 position design's last step): the same
# bounds and templates as x500, single GPC moves allowed (Nu 1), omega_o on a log grid over its admissible
# interval, and objective disturbance: the fastest observer that meets every bound, its nominal step IAE capped.
#   adrc-sitl tune auto --loop position --spec x500-wind --airframe x500 --inner-loop px4 --params x500.yaml --out x500.yaml
base: x500
position:
  search: {N: [100], Nu: [1, 5], omega_o: 12, omega_o_spacing: log, objective: disturbance, step_iae: 0.5}
