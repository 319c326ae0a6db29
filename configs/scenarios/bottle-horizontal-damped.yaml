description: >-
  The control of `bottle-horizontal`: the same bottle with its water critically damped (no slosh).
extends: bottle-horizontal
load: {damping_ratio: 1.0}
