description: >-
  The pendulum with the periodicity term tuned to the long string's period (0.84 Hz: 120 steps at
  100 Hz) and half the kappa, as in the paper's pendulum runs.
extends: pendulum
periodicity: {enabled: true, period_steps: 120}
kappa: 0.2
