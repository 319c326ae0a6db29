description: >-
  The control of `bottle-vertical-half`: its water critically damped.
extends: bottle-vertical-half
load: {damping_ratio: 1.0}
