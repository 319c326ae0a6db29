description: >-
  The arm mounted on a swaying post (hinges at the floor, 1.2 m below the shoulder). At 60 s a hand
  holds the post; the paper reports that holding the post breaks the mode.
duration_s: 100
post: {stiffness_n_m_rad: 450, damping_n_m_s_rad: 2}
schedule:
  - {action: hold_post, at: 60}
measure: {changed_at: 60}
control: post-not-held
