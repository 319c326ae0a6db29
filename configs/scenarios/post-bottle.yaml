description: >-
  The swaying post with the half-full lying bottle at the tip; the post is held at 60 s.
extends: post
load: {type: bottle, orientation: horizontal, fill: 0.5}
control: post-bottle-not-held
