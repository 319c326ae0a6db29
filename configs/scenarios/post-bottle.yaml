description: >-
  The swaying post with the half-full lying bottle at the tip and the bottle runs' periodicity term;
  the post is held at 60 s.
extends: post
load: {type: bottle, orientation: horizontal, fill: 0.5}
periodicity: {enabled: true, period_steps: 62}
kappa: 0.15
