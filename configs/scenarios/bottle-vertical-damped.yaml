description: >-
  The control of `bottle-vertical`: its water critically damped.
extends: bottle-vertical
load: {damping_ratio: 1.0}
