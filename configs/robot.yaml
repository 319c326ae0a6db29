# The real arm with muscle boards running myod's own protocol (configs/myoarm.dbc: position loop, host
# timeout and hold at pretension on the board). A proposal: no public firmware implements it yet. For
# the Myorobotics motor boards that exist use configs/motorboard-robot.yaml.
#   sudo tools/install-service --config configs/robot.yaml
#
# Before the first run (docs/running-on-the-robot.md, docs/hardware.md): each muscle's id on the bus;
# the calibration below is a first guess (the virtual arm's): measure it with `myod calibrate --config
# /etc/myod/myod.yaml --write /etc/myod/calibration.yaml` and set calibration_file: calibration.yaml;
# then `myod check-wiring`.
robot: arm
rate_hz: 100

backend:
  name: can
  options:
    interface: socketcan
    channel: can0
    bus_kwargs: {}
    host_timeout_ms: 100

dep:
  kappa: 0.4
  tau: 40

sensors:
  alpha: 0.3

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
