# The Myorobotics motor driver boards' own CAN API (the "motor-board" profile) on the virtual arm:
# DEP -> watchdog -> myod's host-side position loops -> duty cycles -> emulated DC-motor boards.
#   myod run --config configs/motorboard-sim.yaml [--lockstep --duration 60]
# The boards' IDs (command 0x110 + id, status 0x120 + 2 id) and the DBC for them: myod dbc --config THIS.
robot: arm
rate_hz: 100
seed: 0

backend:
  name: sim-motor
  options:
    motor_half_range_m: 0.012
    two_joint_half_range_m: 0.03
    spring_max_m: 0.05
    initial_tilt_deg: 2.0
    motor_board:
      counts_per_rev: 2000      # encoder counts per motor turn
      gear_ratio: 53
      winch_radius_m: 0.006
      spring_m_per_tick: 2.0e-5
      kp_duty_per_m: 500000.0      # 1 mm of error -> duty 500 of 4000
      kd_duty_per_m_s: 0.0      # the back-EMF damps enough
      kff_duty_per_m_s: 10000.0   # set-point speed feedforward (full duty is 0.2 m/s)
      duty_limit: 4000
      duty_slew_per_cycle: 1000
    motors:                     # the emulated DC motors
      status_period_s: 0.01

dep:
  kappa: 0.4
  tau: 40

sensors:
  alpha: 0.3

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
