description: >-
  The control of `post`: the post is never held.
extends: post
schedule: []
