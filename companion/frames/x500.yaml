# PX4's Holybro X500 as PX4's Gazebo simulation flies it (PX4-gazebo-models models/x500_base/model.sdf and
# models/x500/model.sdf; gz-sim's MulticopterMotorModel; PX4-Autopilot ROMFS/px4fmu_common/init.d-posix/airframes/
# 4001_gz_x500).  Converted to the FRD body frame.
name: x500
description: "Holybro X500 (PX4 gz SITL model x500)"
model: rotors
# base_link 2.0 kg plus four rotor links of 0.016077 kg; inertia of the whole about its centre of mass (the base
# link alone: 0.021667, 0.021667, 0.040)
mass: 2.0643
inertia: [0.023839, 0.023942, 0.0440]
rotors:                       # model.sdf rotor_0..3 poses (+-0.174 m), FLU y and z negated; turningDirection
  - {x: 0.174, y: 0.174, direction: ccw}     # rotor 0, front right
  - {x: -0.174, y: -0.174, direction: ccw}   # rotor 1, rear left
  - {x: 0.174, y: -0.174, direction: cw}     # rotor 2, front left
  - {x: -0.174, y: 0.174, direction: cw}     # rotor 3, rear right
motor_constant: 8.54858e-06   # motorConstant, N s^2 / rad^2
moment_constant: 0.016        # momentConstant, m
max_rotor_speed: 1000.0       # SIM_GZ_EC_MAX (= maxRotVelocity), rad/s at full command
min_rotor_speed: 150.0        # SIM_GZ_EC_MIN, rad/s at zero command while armed
time_constant_up: 0.0125      # timeConstantUp, s
time_constant_down: 0.025     # timeConstantDown, s
thrust_min: 0.12              # MPC_THR_MIN
drag: [0.0, 0.0, 0.0]         # the model has no body drag
rotor_drag: 8.06428e-05       # rotorDragCoefficient: -|w| c v_perp per rotor (0.25 N per m/s at hover, all four)
# What PX4's allocator is told (4001_gz_x500's CA_ROTORn_PX, _PY, _KM): not the model's geometry; the allocator
# normalizes its mix, so the effect is the roll/pitch balance (roll 0.438 and pitch 0.707 per unit torque).
allocation:
  - {px: 0.13, py: 0.22, km: 0.05}
  - {px: -0.13, py: -0.20, km: 0.05}
  - {px: 0.13, py: -0.22, km: -0.05}
  - {px: -0.13, py: 0.20, km: -0.05}
