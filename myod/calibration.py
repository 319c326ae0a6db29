"""Per-muscle calibration: physical units (metres) <-> the normalised values DEP works in.

One piece of code for both directions and every backend: the in-process simulator uses it on metres,
the CAN driver on metres converted from encoder counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from myod.numeric import clip


@dataclass(frozen=True)
class Calibration:
    """Arrays over muscles (config order).

    length_min_m / length_max_m: tendon rest length (motor position) at l = -1 / +1.
    spring_max_m: spring elongation at full scale; s = elongation / spring_max_m - alpha.
    beta: weight of s in x = l + beta * s.
    reach: set points and l may go this far below -1 (the tension reflex's room: safety.reflex_reach).
    """

    length_min_m: np.ndarray
    length_max_m: np.ndarray
    spring_max_m: np.ndarray
    alpha: float
    beta: np.ndarray
    reach: float = 0.0

    @classmethod
    def build(cls, length_min_m, length_max_m, spring_max_m, alpha: float, beta: float | str,
              reach: float = 0.0) -> "Calibration":
        """From per-muscle ranges and the config's ``sensors`` (``beta: auto`` = full scale / half range,
        so x tracks the muscle path length)."""
        low, high = np.asarray(length_min_m, float), np.asarray(length_max_m, float)
        spring_max = np.asarray(spring_max_m, float)
        beta = spring_max / (0.5 * (high - low)) if beta == "auto" else np.full(len(low), float(beta))
        return cls(low, high, spring_max, alpha, beta, reach)

    def __post_init__(self) -> None:
        # Derived once, as (2, n) arrays over [length row, spring row]: the conversion runs every cycle
        # and numpy's per-call cost, not arithmetic, is what it costs.
        centre = 0.5 * (self.length_min_m + self.length_max_m)
        half_range = 0.5 * (self.length_max_m - self.length_min_m)
        n = len(centre)
        derived = {
            "centre_m": centre,
            "half_range_m": half_range,
            "_offset": np.vstack([centre, np.full(n, self.alpha) * self.spring_max_m]),
            "_inv_scale": np.vstack([1.0 / half_range, 1.0 / self.spring_max_m]),
            "_low": np.vstack([np.full(n, -1.0 - self.reach), np.full(n, -self.alpha)]),
            "_high": np.vstack([np.full(n, 1.0), np.full(n, 1.0 - self.alpha)]),
        }
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    def setpoint_m(self, setpoint: np.ndarray) -> np.ndarray:
        """Normalised set point -> rest length in metres, never outside the calibrated range (and reach)."""
        metres = clip(setpoint, -1.0 - self.reach, 1.0)
        metres *= self.half_range_m
        metres += self.centre_m
        return metres

    def normalise(self, raw_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(2, n) metres [tendon length; spring elongation] -> (l, s, x).

        l and s saturate at their sensor ranges ([-1 - reach, 1] and [-alpha, 1 - alpha]).
        """
        ls = raw_m - self._offset
        ls *= self._inv_scale
        clip(ls, self._low, self._high, out=ls)
        l, s = ls
        return l, s, self.beta * s + l
