"""The tunable parameters: the one table of their names, bounds, steps and meaning, and the validation.

The config model (``myod.config.tunable``), the live validation (loop and Zenoh), the Zenoh params
reply and the TUI's keys all read ``BOUNDS``. A change is all-or-nothing: every given value is checked
before any is applied.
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
    step: float  # one fine step (TUI: + / -)
    coarse_step: float  # one coarse step (TUI: ] / [, T / t)
    recommended: tuple[float, float] | None = None  # outside it the TUI warns; the daemon still accepts


BOUNDS: dict[str, Bound] = {
    # kappa: the free arm stays still below about 0.1; above about 1 the motors sit at their limits and
    # tendons are slack much of the time (docs/running-on-the-robot.md).
    "kappa": Bound(1e-3, 10.0, "", "loop gain of the row-normalised C", 0.01, 0.1, (0.1, 1.0)),
    "tau": Bound(1.0, 100_000.0, "steps", "history time scale of C", 1.0, 10.0),
    "bias": Bound(-1.0, 1.0, "", "bias h of the motor output", 0.01, 0.1),
    "r": Bound(1e-12, 1.0, "", "regularisation of 1/|xdot|^2", 1e-4, 1e-3),
    # A meta-controller's signal superimposed on y over Zenoh (myod.control.nudge): its bounds.
    "nudge_max": Bound(0.0, 1.0, "", "largest superimposed signal per muscle (|y|); more is clipped", 0.05, 0.1),
    "nudge_rate": Bound(0.01, 100.0, "1/s", "fastest change of the superimposed signal", 0.1, 1.0),
}


# Where each parameter lives in a config file (its starting value; myod params save writes the dep: ones).
CONFIG_KEYS = {"kappa": "dep.kappa", "tau": "dep.tau", "bias": "dep.bias", "r": "dep.r", "nudge_max": "nudge.max",
               "nudge_rate": "nudge.rate_per_s"}


def stepped(name: str, value: float, steps: int, coarse: bool = False) -> float:
    """``value`` moved by ``steps`` fine (or coarse) steps of parameter ``name``, rounded to the step:
    what a key press asks for. Not clipped: a step beyond the bounds is refused by ``validate``."""
    bound = BOUNDS[name]
    return round(value + steps * (bound.coarse_step if coarse else bound.step), 6)


def outside_recommended(name: str, value: float) -> str | None:
    """A warning when ``value`` is valid but outside the parameter's recommended range, else None."""
    recommended = BOUNDS[name].recommended
    if recommended is None or recommended[0] <= value <= recommended[1]:
        return None
    return f"{name} {value:g} is outside the recommended {recommended[0]:g} .. {recommended[1]:g}"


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
    return {name: {"value": current[name], "min": b.low, "max": b.high, "unit": b.unit, "description": b.description,
                   "step": b.step, "recommended": None if b.recommended is None else list(b.recommended)}
            for name, b in BOUNDS.items()}
