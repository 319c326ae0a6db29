description: >-
  A hand grabs the arm's tip at 10 s, moves it forward and back (0.3 Hz, +-5 cm) until 40 s, then lets
  go. The paper reports that the arm first resists, then follows, and keeps the imposed pattern after
  the release.
duration_s: 90
hand: {timeconst_s: 0.1, torquescale: 0.1}
schedule:
  - {action: grab, at: 10}
  - {action: impose, at: 10, until: 40, amplitude_m: 0.05, frequency_hz: 0.3, axis: [1, 0, 0]}
  - {action: release, at: 40}
measure: {imposed_hz: 0.3, released_at: 40}
control: handshake-no-hand
