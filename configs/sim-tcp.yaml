# The daemon side of the two-process setup: the CAN driver talks to `myod sim` as to hardware.
#   terminal 1:  myod sim                        (virtual arm + boards, socketcand on 127.0.0.1:29536)
#   terminal 2:  myod run --config configs/sim-tcp.yaml
# With vcan on Linux, run `myod sim --interface socketcan --channel vcan0` and set interface: socketcan,
# channel: vcan0 below (bus_kwargs: {}).
robot: arm
rate_hz: 100

backend:
  name: can
  options:
    interface: socketcand
    channel: can0
    bus_kwargs: {host: 127.0.0.1, port: 29536, tcp_tune: true}
    host_timeout_ms: 100

dep:
  kappa: 0.4
  tau: 40

sensors:
  alpha: 0.3

# The virtual boards report motor positions from an encoder zero at the neutral posture:
# +-12 mm around it is l = +-1 (+-30 mm for the two-joint muscle), as in configs/sim.yaml. On the robot these come from calibration.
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
