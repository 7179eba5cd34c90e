"""The vehicle's ground truth file (``--truth-csv``, ``truth.csv`` of a run folder): its columns, shared by the
vehicle that writes it (:mod:`sim_bridge.server`) and launch's report that reads it
(:func:`sim_bridge.launch.report.read_truth_csv`), so that reading one does not load the other."""

# Simulation time, the true paper-frame pose and the drag force the air puts on the vehicle (N, paper frame;
# Vehicle.drag_force), one row per armed period.
TRUTH_COLUMNS = ("time_usec", "x", "y", "z", "phi", "theta", "psi", "drag_x", "drag_y", "drag_z")
