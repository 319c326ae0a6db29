description: >-
  The lying bottle half full (0.38 kg of water, slosh about 1.4 Hz). The paper reports long-lived shaking modes with more water.
extends: bottle-horizontal
load: {fill: 0.5}
control: bottle-horizontal-half-damped
