"""The vehicle's ground truth file (``--truth-csv``, ``truth.csv`` of a run folder), and beside the truth its own
attitude loop's estimate of the disturbance: its columns, shared by the vehicle that writes it
(:mod:`sim_bridge.server`) and launch's report that reads it (:func:`sim_bridge.launch.report.read_truth_csv`), so
that reading one does not load the other."""

# Simulation time, the true paper-frame pose, the drag force the air puts on the vehicle (N, paper frame;
# Vehicle.drag_force), eq. (50)'s disturbance the dynamics applies (rad/s^2 on roll, pitch, yaw;
# Vehicle.attitude_disturbance) and the vehicle's own attitude ESOs' estimate of it, z3 (rad/s^2; NaN without
# them; Vehicle.attitude_disturbance_estimate), one row per armed period.
TRUTH_COLUMNS = ("time_usec", "x", "y", "z", "phi", "theta", "psi", "drag_x", "drag_y", "drag_z",
                 "dist_phi", "dist_theta", "dist_psi", "z3_phi", "z3_theta", "z3_psi")
# The columns files of earlier versions end with (each a prefix of TRUTH_COLUMNS): the pose, then the drag.
TRUTH_VERSIONS = (TRUTH_COLUMNS[:TRUTH_COLUMNS.index("drag_x")], TRUTH_COLUMNS[:TRUTH_COLUMNS.index("dist_phi")],
                  TRUTH_COLUMNS)
# The groups launch's report reads: the pose its IAE needs, the drag (disturbance.png), eq. (50)'s disturbance
# and the attitude ESOs' estimate of it (attitude-disturbance.png).
POSE_COLUMNS = ("x", "y", "z", "psi")
DRAG_COLUMNS = TRUTH_COLUMNS[TRUTH_COLUMNS.index("drag_x"):TRUTH_COLUMNS.index("dist_phi")]
ATTITUDE_DISTURBANCE_COLUMNS = TRUTH_COLUMNS[TRUTH_COLUMNS.index("dist_phi"):]
