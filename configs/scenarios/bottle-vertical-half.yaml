description: >-
  The upright bottle half full.
extends: bottle-vertical
load: {fill: 0.5}
control: bottle-vertical-half-damped
