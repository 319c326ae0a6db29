# myod default configuration: the MuJoCo virtual arm in the daemon's process.
# Every key is described in docs/configuration.md.
robot: arm
rate_hz: 100          # control rate (Hz)
seed: 0               # seeds the virtual arm's start pose and sensor noise

backend:
  name: sim-can
  options:
    motor_half_range_m: 0.012  # l = +-1 is the neutral rest length +-12 mm ...
    two_joint_half_range_m: 0.03  # ... and +-30 mm for the biarticular muscle
    spring_max_m: 0.05         # spring full scale 50 mm (100 N at 2000 N/m)
    speed_limit_m_s: 0.2       # motor speed limit
    initial_tilt_deg: 2.0      # random (seeded) start tilt of the shoulder

dep:
  kappa: 0.4     # loop gain; the free arm moves by itself from kappa_c = 0.066 (myod explore: docs/explore.md)
  tau: 40        # history time scale of C in control steps (0.4 s at 100 Hz)
  theta: 1       # time lag of the learning rule, control steps
  r: 1.0e-3      # regularisation of 1/|xdot|^2
  lam: 1.0e-6    # regularisation of the row normalisation
  bias: 0.0
  periodicity:
    enabled: false
    period_steps: 100
  soft_start_s: 3.0  # output gain ramps in over 3 s after start or reset (0: the paper's controller)

sensors:
  alpha: 0.3     # pretension: s = 0 at 30 % of spring full scale (15 mm, 30 N)
  beta: auto     # x = l + beta*s tracks the muscle path length

# The paper's run had two shoulder muscles disconnected: set connected: false on two of them to reproduce it.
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
