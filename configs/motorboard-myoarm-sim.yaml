# The Myorobotics motor driver boards' own CAN API (the "motor-board" profile) on the MyoMuscle arm
# (configs/sim-myoarm.yaml: progressive springs, the shoulder in its cup), with the boards' motors,
# gearboxes and sensors from the MyoMuscle's data (docs/virtual-arm.md):
#   myod run --config configs/motorboard-myoarm-sim.yaml --lockstep --duration 60
# The host knows each spring's force (spring_type): the state and the TUI show tension in N.
robot: arm
rate_hz: 100
seed: 0

backend:
  name: sim-motor
  options:
    springs: myomuscle
    shoulder: socket
    motor_half_range_m: 0.02
    two_joint_half_range_m: 0.04
    mechanical_half_range_m: 0.08  # the motors' travel either side: room for the reflex beyond l = -1
    muscle_unit_kg: 0.4         # assumed (not public): the biceps' and triceps' units ride on the upper arm
    initial_tilt_deg: 2.0
    motor_board:
      counts_per_rev: 2048      # 512 lines read 4x per motor turn
      gear_ratio: 53
      winch_radius_m: 0.0045    # the spindle (Roboy's models also use 5 and 5.5 mm)
      spring_m_per_tick: 1.5e-5 # the magnetic strip: 15 um of spring compression per count
      kp_duty_per_m: 500000.0   # 1 mm of error -> duty 500 of 4000
      kd_duty_per_m_s: 0.0
      kff_duty_per_m_s: 27800.0 # full duty at the no-load tendon speed, 0.144 m/s (31.9 rad/s x 4.5 mm)
      duty_limit: 4000
      duty_slew_per_cycle: 1000
      # Holding a tendon still takes current on this gearbox (no friction is public, so none is modelled):
      # at the over-tension level (15 mm of compression, about 260 N) between 0.9 and 2.6 A, the window
      # its 0.59 efficiency leaves. The stall watch must not take that for a stalled motor.
      stall_current_ma: 3000
      over_current_ma: 6000     # 0.2 s at 3/4 of the driver's (assumed) 8 A limit
      spring_type:              # tendon force (N) from strip counts: the Myorobotics host's fit of the D-311
        {shoulder_front: myorobotics-soft, shoulder_front_lat: myorobotics-soft, shoulder_lat: myorobotics-soft,
         shoulder_back_lat: myorobotics-soft, shoulder_back: myorobotics-soft, shoulder_back_med: myorobotics-soft,
         shoulder_med: myorobotics-soft, shoulder_front_med: myorobotics-soft, biceps: myorobotics-soft,
         triceps: myorobotics-soft, biarticular: myorobotics-soft}
    motors:                     # the emulated MyoMuscle motors (sim_backend/myomuscle.py, MOTOR)
      supply_v: 24.0
      resistance_ohm: 0.797
      torque_constant_nm_a: 0.0142
      inertia_kg_m2: 4.49e-7
      current_limit_a: 8.0
      gear_efficiency: 0.59
      friction_nm: 0.0
      viscous_nm_s: 0.0
      status_period_s: 0.01

dep:
  kappa: 0.6
  tau: 40

sensors:
  alpha: 0.1

muscles:
  - {name: shoulder_front,     id: 0}
  - {name: shoulder_front_lat, id: 1}
  - {name: shoulder_lat,       id: 2}
  - {name: shoulder_back_lat,  id: 3}
  - {name: shoulder_back,      id: 4}
  - {name: shoulder_back_med,  id: 5}
  - {name: shoulder_med,       id: 6}
  - {name: shoulder_front_med, id: 7}
  - {name: biceps,             id: 8}
  - {name: triceps,            id: 9}
  - {name: biarticular,        id: 10}
