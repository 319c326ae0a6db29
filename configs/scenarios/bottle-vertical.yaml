description: >-
  An upright bottle (radius 3.5 cm, 20 cm tall, 0.75 l), a quarter full, held at the tip; its water
  sloshes sideways at about 3.6 Hz.
duration_s: 120
load: {type: bottle, orientation: vertical, fill: 0.25}
control: bottle-vertical-damped
