"""``myod jog``: move one tendon by hand, through the same loop and watchdog as ``myod run``.

The jog is a set-point source that stands in for the controller: the chosen muscle's set point moves
towards its goal at ``speed`` (l units per second), every other muscle holds the safe posture (l = 0,
every tendon at pretension). The watchdog filters every cycle as always: the rate limit, the release
block (never paid out below the tension floor), the over-tension block (never shortened above it), the
reflex and every trip. At the end, or on Ctrl-C, the shutdown ramp takes the set points home.
"""

from __future__ import annotations

import numpy as np

from myod.backend import Measurement

JOG_SPEED_PER_S = 0.5  # l units per second: how fast a jog moves a set point unless told otherwise


class Jog:
    """Set points for the connected muscles: one muscle towards ``goal``, the others at 0."""

    def __init__(self, connected_names: list[str], muscle: str, goal: float, speed_per_s: float,
                 period_s: float) -> None:
        self.index = connected_names.index(muscle)
        self.goal, self.step_size = goal, speed_per_s * period_s
        self.target = np.zeros(len(connected_names))

    def __call__(self, x: np.ndarray, measurement: Measurement) -> np.ndarray:
        here = self.target[self.index]
        self.target[self.index] = here + float(np.clip(self.goal - here, -self.step_size, self.step_size))
        return self.target.copy()

    @property
    def arrived(self) -> bool:
        return abs(self.target[self.index] - self.goal) < 1e-9


def in_range(goal: float) -> bool:
    """A jog's goal must lie in the calibrated range, l in [-1, 1] (beyond -1 only the reflex goes)."""
    return -1.0 <= goal <= 1.0


def jog_goal(by: float | None, to: float | None) -> float:
    """The goal in l units from --by (from the safe posture, l = 0) or --to, inside the calibrated range
    [-1, 1]; ValueError if not."""
    goal = by if by is not None else to
    if goal is None or not in_range(goal):
        raise ValueError(f"the goal l = {goal} is outside the calibrated range [-1, 1]")
    return goal


def jog_request(muscle: object, to: object, connected: list[str]) -> tuple[str, float]:
    """A jog asked for from outside (Zenoh): a connected muscle's name and a goal l in [-1, 1];
    ValueError saying what is wrong."""
    if not isinstance(muscle, str) or muscle not in connected:
        raise ValueError(f"jog: muscle must be one of {', '.join(connected)}")
    if isinstance(to, bool) or not isinstance(to, (int, float)) or not in_range(float(to)):
        raise ValueError("jog: to must be a number in [-1, 1] (l, the calibrated range)")
    return muscle, float(to)
