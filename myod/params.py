"""The tunable parameters: names, bounds, validation. One place, used by the loop, Zenoh and the TUI.

A change is all-or-nothing: every given value is checked before any is applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    low: float
    high: float
    unit: str
    description: str


BOUNDS: dict[str, Bound] = {
    "kappa": Bound(1e-3, 10.0, "", "loop gain of the row-normalised C"),
    "tau": Bound(1.0, 100_000.0, "steps", "history time scale of C"),
    "bias": Bound(-1.0, 1.0, "", "bias h of the motor output"),
    "r": Bound(1e-12, 1.0, "", "regularisation of 1/|xdot|^2"),
}


class ParamError(ValueError):
    """A rejected parameter change; the message names the parameter and why. Nothing was applied."""


def validate(changes: object) -> dict[str, float]:
    """Check a requested change (a mapping name -> number) and return it as floats, or raise ParamError."""
    if not isinstance(changes, dict) or not changes:
        raise ParamError('expected a JSON object of parameters, e.g. {"kappa": 0.5}')
    checked = {}
    for name, value in changes.items():
        bound = BOUNDS.get(name)
        if bound is None:
            raise ParamError(f"{name}: unknown parameter; tunable: {', '.join(BOUNDS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{name}: must be a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name}: must be finite, got {value}")
        if not bound.low <= value <= bound.high:
            raise ParamError(f"{name}: {value:g} is outside [{bound.low:g}, {bound.high:g}]")
        checked[name] = value
    return checked


def describe(current: dict[str, float]) -> dict:
    """All tunable parameters with their values and bounds (the params reply)."""
    return {name: {"value": current[name], "min": b.low, "max": b.high, "unit": b.unit, "description": b.description}
            for name, b in BOUNDS.items()}
