description: >-
  A lying bottle (radius 3 cm, 16 cm long), a quarter full of water, held at the tip; its water
  sloshes along the bottle at about 1.2 Hz. The paper reports that shaking modes with little water are
  short-lived.
duration_s: 120
load: {type: bottle, orientation: horizontal, fill: 0.25}
control: bottle-horizontal-damped
