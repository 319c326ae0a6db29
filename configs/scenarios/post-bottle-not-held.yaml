description: >-
  The control of `post-bottle`: the post is never held.
extends: post-bottle
schedule: []
