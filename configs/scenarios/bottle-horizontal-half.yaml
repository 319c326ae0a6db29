description: >-
  The lying bottle half full (slosh about 1.6 Hz). The paper reports long-lived shaking modes with more water.
extends: bottle-horizontal
load: {fill: 0.5}
control: bottle-horizontal-half-damped
