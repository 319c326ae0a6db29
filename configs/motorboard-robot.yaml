# The real arm with the Myorobotics motor driver boards that exist (their public CAN API: duty cycle out,
# encoder / current / spring ticks in, no timeout): the motor-board profile on SocketCAN can0. What
# `sudo tools/install-service` installs by default, together with myod-guard.service (the boards have no
# timeout: the guard stops the motors when the daemon goes quiet).
#
# Before the first run (docs/running-on-the-robot.md, docs/hardware.md):
#   - motor_board: your boards' IDs (motor_board.ids), counts per revolution, gear ratio, winch radius and
#     the spring encoder's metres per tick, from the arm's build;
#   - each motor's signs and spring zero (the API leaves them to the board): with the arm on its stand,
#     `myod check-wiring --config /etc/myod/myod.yaml --write /etc/myod/wiring.yaml` measures them and
#     catches swapped IDs; then set wiring_file: wiring.yaml. Until then myod run, calibrate and jog refuse;
#   - the calibration below is a first guess (the virtual arm's); measure it on the stand with
#     `myod calibrate --config /etc/myod/myod.yaml --write /etc/myod/calibration.yaml` and set
#     calibration_file: calibration.yaml.
robot: arm
rate_hz: 100

backend:
  name: can
  options:
    interface: socketcan
    channel: can0
    bus_kwargs: {}
    profile: motor-board
    motor_board:
      counts_per_rev: 2000
      gear_ratio: 53
      winch_radius_m: 0.006
      spring_m_per_tick: 2.0e-5
      kp_duty_per_m: 500000.0
      kff_duty_per_m_s: 10000.0

dep:
  kappa: 0.4
  tau: 40

sensors:
  alpha: 0.3

# wiring_file: wiring.yaml             # written by myod check-wiring --write: signs and spring zeros
# calibration_file: calibration.yaml   # written by myod calibrate; overrides the first guesses below
x-calibration: &cal {length_min_m: -0.012, length_max_m: 0.012, spring_max_m: 0.05}
x-two-joint: &cal2 {length_min_m: -0.03, length_max_m: 0.03, spring_max_m: 0.05}
muscles:
  - {name: shoulder_front,     id: 0,  calibration: *cal}
  - {name: shoulder_front_lat, id: 1,  calibration: *cal}
  - {name: shoulder_lat,       id: 2,  calibration: *cal}
  - {name: shoulder_back_lat,  id: 3,  calibration: *cal}
  - {name: shoulder_back,      id: 4,  calibration: *cal}
  - {name: shoulder_back_med,  id: 5,  calibration: *cal}
  - {name: shoulder_med,       id: 6,  calibration: *cal}
  - {name: shoulder_front_med, id: 7,  calibration: *cal}
  - {name: biceps,             id: 8,  calibration: *cal}
  - {name: triceps,            id: 9,  calibration: *cal}
  - {name: biarticular,        id: 10, calibration: *cal2}
