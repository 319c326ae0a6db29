description: >-
  The control of `pendulum`: the same arm, controller and times with no weight (and so no string
  to shorten).
extends: pendulum
load: null
schedule: []
