# Section V-B, Table 3: disturbance rejection.
name: disturbance
description: "Set-point (1,1,1) -> (0,0,0), psi_d = 1, with +10% parameters, noise and eq. (50) disturbances (Table 3)"
paper_table: 3
duration: 10.0
reference: {kind: step, position: [0.0, 0.0, 0.0], psi: 1.0}
inversion: paper
controllers: [pid, adrc, adrc-gpc]
control: {T: 0.005}
conditions:                 # the simulated vehicle's (sim_bridge VehicleConditions)
  physics_dt: 0.001
  seed: 1
  initial_position: [1.0, 1.0, 1.0]
  initial_attitude: [0.0, 0.0, 0.0]
  # "The model parameters in Table 1 are perturbed by 10%": the paper gives no direction.
  # Assumption: every Table 1 parameter of the true vehicle is 10% larger than the nominal one
  # the controllers and the nominal allocation assume (g is a constant, not perturbed).
  perturbation: {m: 0.1, kf: 0.1, Jx: 0.1, Jy: 0.1, Jz: 0.1, kc: 0.1}
  disturbance: {kind: paper}      # eq. (50) on the attitude accelerations
  # Noise powers of Section V-B, the parameter of Simulink's band-limited white noise block, drawn as that
  # block draws them at its default sample time (the defaults convention: simulink, sample_time: 0.1): a
  # sample of variance power / Ts held Ts -> sigma 7.07e-4 m (position), 1.0e-3 rad (attitude).  Reading
  # (README, "Where we differ from the paper"): convention: per-period with sample_time: 0.005 draws one of
  # variance power / 0.005 every control period (sigma 3.16e-3 m, 4.47e-3 rad).
  noise: {position_power: 5.0e-8, attitude_power: 1.0e-7}
