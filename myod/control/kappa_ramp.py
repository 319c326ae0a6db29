"""``myod run --find-kappa``: on the robot, kappa raised in small stairs until the arm first moves by
itself; kappa_c reported by the rule ``myod explore`` uses on the virtual arm (docs/explore.md).

The ramp is a staircase, not a slope: each stair holds kappa for ``dwell_s`` and measures the sensors'
spread over its second half, so each stair is a small settled run like a point of explore's sweep, and
the same ``critical_gain`` judges them. It changes kappa only through ``ControlLoop.apply_params`` (the
tunables' bounds, an event each stair), on the loop's own thread, and only while RUNNING with a valid
reading from every connected sensor: anything else (a trip, a hold, an E-stop, a pause, a sensor without
data) aborts it and puts kappa back where it started, as does someone else changing kappa meanwhile
(theirs is kept). It ends at the first stair that moves by itself after
another one that did (two in a row: one burst is not an onset), or at the top of its range.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from myod.analysis.explore import EXCITED_FACTOR, amplitude, critical_gain
from myod.events import Event

CONFIRM_STAIRS = 2  # excited stairs in a row before the onset counts


@dataclass(frozen=True)
class RampPlan:
    """FROM:TO:STEP and the dwell of each stair."""

    start: float = 0.01
    stop: float = 0.6
    step: float = 0.01
    dwell_s: float = 10.0

    @classmethod
    def parse(cls, text: str, dwell_s: float = 10.0) -> "RampPlan":
        """``FROM:TO:STEP`` (kappa), e.g. 0.01:0.6:0.01; ValueError saying what is wrong."""
        parts = text.split(":")
        try:
            start, stop, step = (float(v) for v in parts)
        except ValueError:
            raise ValueError(f"--find-kappa {text!r}: expected FROM:TO:STEP, e.g. 0.01:0.6:0.01") from None
        if not all(math.isfinite(v) for v in (start, stop, step)) or not 0 < start < stop or not 0 < step <= stop - start:
            raise ValueError(f"--find-kappa {text!r}: needs 0 < FROM < TO and 0 < STEP <= TO - FROM")
        if not 1.0 <= dwell_s <= 600:
            raise ValueError(f"--find-kappa-dwell {dwell_s:g}: from 1 to 600 s")
        return cls(start, stop, step, dwell_s)


class KappaRamp:
    """Drives one ramp from ``on_cycle`` (the loop's own thread); ``done`` once it has a result."""

    def __init__(self, loop, plan: RampPlan) -> None:  # noqa: ANN001 - a ControlLoop
        self.loop, self.plan = loop, plan
        self.stair_steps = max(2, round(plan.dwell_s / loop.period_s))
        self.kappas: list[float] = []
        self.amplitudes: list[float] = []
        self.kappa_c: float | None = None
        self.outcome: str | None = None  # what happened, once done
        self._x: list[np.ndarray] = []
        self._settle = round(loop.config.dep.soft_start_s / loop.period_s)  # DEP's soft start first
        self._started = False  # the loop has been RUNNING since the ramp began
        self._names = {m.name for m in loop.config.muscles if m.connected}
        self._set_kappa(plan.start)  # before the first cycle: never a cycle at the config's kappa

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def on_cycle(self, cycle) -> None:  # noqa: ANN001 - a Cycle
        if self.done:
            return
        if not self._started:
            self._started = cycle.state == "RUNNING"
            if not self._started:
                return
        if cycle.state != "RUNNING":
            self._abort(f"the loop left RUNNING ({cycle.state}: {cycle.reason})", restore=True)
        elif cycle.params["kappa"] != self._set:
            self._abort(f"kappa was changed to {cycle.params['kappa']:g} by someone else", restore=False)
        elif not cycle.measurement.valid[self.loop.connected].all():
            bad = [name for name, ok in zip(self.loop.config.muscle_names, cycle.measurement.valid)
                   if not ok and name in self._names]
            self._abort(f"no valid reading from {', '.join(bad)}: the onset is judged on every sensor", restore=True)
        elif self._settle > 0:
            self._settle -= 1
        else:
            self._x.append(cycle.measurement.x[self.loop.connected])
            if len(self._x) >= self.stair_steps:
                self._end_stair()

    def _end_stair(self) -> None:
        self.kappas.append(self._set)
        self.amplitudes.append(amplitude(np.array(self._x[len(self._x) // 2:])))
        self._x = []
        excited = np.array(self.amplitudes) > EXCITED_FACTOR * min(self.amplitudes)
        if len(excited) > CONFIRM_STAIRS and excited[-CONFIRM_STAIRS:].all():
            self.kappa_c = critical_gain(self.kappas, self.amplitudes)
        if self.kappa_c is not None:
            self._finish(f"kappa_c {self.kappa_c:.3g}: the arm moved by itself from kappa {self._onset():g} on "
                         f"(sensor spread {self.amplitudes[-1]:.3g} against {min(self.amplitudes):.3g} still)")
        elif self._set + self.plan.step > self.plan.stop + 1e-12:
            self._abort(f"no self-excitation up to kappa {self._set:g} (sensor spread at most "
                        f"{max(self.amplitudes):.3g}, still {min(self.amplitudes):.3g}; if the arm moved from the "
                        "first stair on, start lower)", restore=True)
        else:
            self._set_kappa(round(self._set + self.plan.step, 10))

    def _onset(self) -> float:
        """The first stair of the excited run that ended the ramp."""
        floor = EXCITED_FACTOR * min(self.amplitudes)
        i = len(self.amplitudes)
        while i > 0 and self.amplitudes[i - 1] > floor:
            i -= 1
        return self.kappas[i]

    def _set_kappa(self, kappa: float) -> None:
        self.loop.apply_params({"kappa": kappa})
        self._set = self.loop.controller.kappa  # the kappa this ramp last set

    def _finish(self, text: str) -> None:
        self.outcome = text
        self.loop.kappa_c = self.kappa_c
        self.loop.events.add(Event(self.loop.stats.robot_time_s, "kappa_c", f"find-kappa: {text}"))

    def _abort(self, why: str, *, restore: bool) -> None:
        self.outcome = f"aborted: {why}"
        if restore:
            self.loop.apply_params({"kappa": self.plan.start})
        back = f"; kappa back to {self.loop.controller.kappa:g}" if restore else ""
        self.loop.events.add(Event(self.loop.stats.robot_time_s, "kappa_ramp_aborted", f"find-kappa {self.outcome}{back}",
                                   level=logging.WARNING))
