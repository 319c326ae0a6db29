description: >-
  The upright bottle half full.
extends: bottle-vertical
load: {fill: 0.5}
periodicity: {enabled: true, period_steps: 26}
kappa: 0.1
