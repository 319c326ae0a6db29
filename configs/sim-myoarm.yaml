# The virtual arm built from the Myorobotics muscle unit's public data (docs/virtual-arm.md, "The
# MyoMuscle arm"): each tendon pulls through a MyoMuscle spring (Gutekunst D-311 behind its two pulleys,
# 8-9.5 kN/m on the tendon, the sensor reading its compression in 15 um counts), and the humeral head
# is a 40 mm ball in a cup held there by the tendons alone, so slack tendons let it dislocate.
#   myod run --config configs/sim-myoarm.yaml --lockstep --duration 60
# The experiments' report runs on configs/sim.yaml; on this arm none of the paper's claims reproduces
# (docs/experiments-myoarm-results.md). Calibrate a robot like it with myod calibrate --ranges guided.
robot: arm
rate_hz: 100
seed: 0

backend:
  name: sim-can
  options:
    springs: myomuscle          # spring full scale: the D-311's whole travel, 21.7 mm of compression
    shoulder: socket
    motor_half_range_m: 0.02    # l = +-1 is +-20 mm of tendon: about +-15 degrees of shoulder elevation
    two_joint_half_range_m: 0.04  # ... and +-40 mm for the biarticular muscle
    mechanical_half_range_m: 0.08  # the motors' travel either side: room for the reflex beyond l = -1
    muscle_unit_kg: 0.4         # assumed (not public): the biceps' and triceps' units ride on the upper arm
    speed_limit_m_s: 0.2
    initial_tilt_deg: 2.0

dep:
  kappa: 0.6    # the free arm's rule: the least of 0.4, 0.5, 0.6, 0.8 at which it moves in every 5 s of 30 s
                # for seeds 0-2 with no trip (0.4: still for 30 s at seed 0; 0.5: SAFE_HOLD at seed 0)
  tau: 40
  theta: 1
  r: 1.0e-3
  lam: 1.0e-6
  soft_start_s: 3.0

sensors:
  alpha: 0.1     # pretension: 10 % of the spring's travel (2.2 mm of compression, about 34 N), the paper's alpha
  beta: auto     # 21.7 mm / 20 mm: about 1.1 (the paper: 1)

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
