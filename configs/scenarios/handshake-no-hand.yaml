description: >-
  The control of `handshake`: the hand never grabs; the free arm, measured over the same times.
extends: handshake
schedule: []
