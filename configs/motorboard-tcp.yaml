# The daemon side of the two-process motor-board setup: the motor-board profile over TCP to `myod sim`.
#   terminal 1:  myod sim --config configs/motorboard-sim.yaml      (emulated motor boards, 127.0.0.1:29536)
#   terminal 2:  myod guard --config configs/motorboard-tcp.yaml     (stops the motors if the daemon goes quiet)
#   terminal 3:  myod run --config configs/motorboard-tcp.yaml
# On the robot: interface socketcan, channel can0, bus_kwargs {}, your boards' IDs under motor_board.ids and
# the measured calibration of each muscle.
robot: arm
rate_hz: 100

backend:
  name: can
  options:
    interface: socketcand
    channel: can0
    bus_kwargs: {host: 127.0.0.1, port: 29536, tcp_tune: true}
    profile: motor-board
    # A silent motor is latched at duty 0 after this many cycles without status: 80 ms here, where the
    # boards are a simulator over TCP on the same, possibly busy, machine (default 3 on a real bus).
    stale_after_cycles: 8
    motor_board:
      counts_per_rev: 2000
      gear_ratio: 53
      winch_radius_m: 0.006
      spring_m_per_tick: 2.0e-5
      kp_duty_per_m: 500000.0
      kff_duty_per_m_s: 10000.0
      # Each motor's signs and spring zero, as myod check-wiring --only signs measured them on myod sim's
      # emulated boards (all wired the host's way). On a robot: check-wiring --write wiring.yaml and
      # wiring_file: wiring.yaml instead (myod run refuses a motor whose signs are not stated).
      direction: &all_plus {shoulder_front: 1, shoulder_front_lat: 1, shoulder_lat: 1, shoulder_back_lat: 1,
                            shoulder_back: 1, shoulder_back_med: 1, shoulder_med: 1, shoulder_front_med: 1,
                            biceps: 1, triceps: 1, biarticular: 1}
      encoder_sign: *all_plus
      spring_sign: *all_plus
      spring_offset_ticks: {shoulder_front: 0, shoulder_front_lat: 0, shoulder_lat: 0, shoulder_back_lat: 0,
                            shoulder_back: 0, shoulder_back_med: 0, shoulder_med: 0, shoulder_front_med: 0,
                            biceps: 0, triceps: 0, biarticular: 0}

dep:
  kappa: 0.4
  tau: 40

sensors:
  alpha: 0.3

# Motor positions from the encoder zero at the neutral posture, as the emulated boards report them.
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
