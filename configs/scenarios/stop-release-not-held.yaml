description: >-
  The control of `stop-release`: the arm is never held.
extends: stop-release
schedule: []
