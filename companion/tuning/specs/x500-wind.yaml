# The x500's specifications with a search for wind: the same bounds and templates as x500, single GPC moves
# allowed (Nu 1), omega_o on a log grid over its admissible interval, and objective disturbance: the fastest
# observer that meets every bound, its nominal step IAE capped (README, "Wind, drag and the disturbance estimate").
#   adrc-sitl tune auto --loop position --spec x500-wind --airframe x500 --inner-loop px4 \
#       --params companion/airframes/x500.yaml --out wind-design.yaml
base: x500
position:
  search: {N: [100], Nu: [1, 5], omega_o: 12, omega_o_spacing: log, objective: disturbance, step_iae: 0.5}
