description: >-
  Nothing attached. The paper reports pseudo-random sequences of different poses.
duration_s: 120
