description: >-
  A lying bottle (radius 3.5 cm, 20 cm long, 0.75 l), a quarter full of water (0.19 kg), held at
  the tip; its water sloshes along the bottle at about 1.0 Hz. The paper reports that shaking modes with little water are
  short-lived.
duration_s: 120
load: {type: bottle, orientation: horizontal, fill: 0.25}
control: bottle-horizontal-damped
