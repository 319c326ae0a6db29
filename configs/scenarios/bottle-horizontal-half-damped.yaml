description: >-
  The control of `bottle-horizontal-half`: its water critically damped.
extends: bottle-horizontal-half
load: {damping_ratio: 1.0}
