description: >-
  An upright bottle (radius 3 cm, 16 cm tall), a quarter full, held at the tip; its water sloshes
  sideways at about 3.9 Hz.
duration_s: 120
load: {type: bottle, orientation: vertical, fill: 0.25}
control: bottle-vertical-damped
