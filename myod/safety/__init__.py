"""Everything that keeps a tendon robot safe, in one place (docs/safety.md):

- ``watchdog``: the tension watchdog, the only path from any set point to the motors (rate limit,
  clamp, release block, tension reflex, over-tension stop, slack trips);
- ``supervisor``: the safety states (RUNNING, PAUSED, SAFE_HOLD, ESTOP, FAULT) and the operator
  commands that move between them;
- ``trips``: the loop-side trips (invalid sensor data, backend faults, overruns) and the ramp to the
  safe posture, where every tendon is at pretension.
"""
