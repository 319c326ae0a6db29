"""The loop-side trips and the ramp to the safe posture.

The tension watchdog judges each muscle's spring; these judge the loop and the robot link as a whole:
consecutive cycles without valid sensor data, faults the backend reports (boards holding, bus-off, a
reboot), loop overruns. Each trips the supervisor with a reason that names what happened.
"""

from __future__ import annotations

import logging

import numpy as np

from myod.backend import Measurement
from myod.config import Config
from myod.events import Event, EventLog
from myod.numeric import clip
from myod.safety.supervisor import Supervisor



def ramp_home(setpoints: np.ndarray, max_step: float) -> None:
    """One step of the ramp to the safe posture l = 0 (every tendon at pretension), in place."""
    setpoints -= clip(setpoints, -max_step, max_step)


class LoopTrips:
    """Counts what goes wrong across cycles and trips the supervisor when it lasts."""

    def __init__(self, config: Config, supervisor: Supervisor, events: EventLog, connected_idx: np.ndarray) -> None:
        self.config = config
        self.supervisor = supervisor
        self.events = events
        self.connected_idx = connected_idx
        self.invalid_run = 0
        self._overruns: list[float] = []
        self._backend_faults: list[str] = []
        self._grace_until = 0

    def valid(self) -> None:
        self.invalid_run = 0

    def invalid(self, measurement: Measurement, now: float) -> None:
        """A cycle without valid data from every connected muscle: SAFE_HOLD after
        ``invalid_cycles_fault`` of them in a row, FAULT when nothing at all came for ten times as long."""
        self.invalid_run += 1
        limit = self.config.safety.invalid_cycles_fault
        if self.invalid_run in (limit, 10 * limit):
            bad = (~measurement.valid | ~np.isfinite(measurement.x))[self.connected_idx]
            names = [self.config.muscle_names[i] for i, b in zip(self.connected_idx, bad) if b]
            if self.invalid_run == limit:
                self.supervisor.trip(f"no valid sensor data from {', '.join(names)} for {limit} cycles", now)
            elif bad.all():  # nothing at all from the robot, for long
                self.supervisor.fail(f"no valid sensor data from any muscle for {self.invalid_run} cycles", now)

    def backend(self, faults: list[str], now: float, steps: int) -> None:
        """Backend faults trip SAFE_HOLD; after clear_fault they may get a short grace to resolve
        (re-arming boards takes a few frames), then trip again if they persist."""
        for fault in faults:
            if fault not in self._backend_faults:
                self.events.add(Event(now, "backend", fault, level=logging.ERROR))
        self._backend_faults = faults
        if faults and steps >= self._grace_until:
            self.supervisor.trip("; ".join(faults), now)

    def cleared(self, steps: int, grace_cycles: int) -> None:
        """The operator cleared the faults at cycle ``steps``; the backend's faults have ``grace_cycles``
        to resolve (``Backend.clear_grace_cycles``)."""
        self.invalid_run = 0
        self._grace_until = steps + grace_cycles

    def overrun(self, robot_time_s: float, now: float) -> None:
        """One overrun at ``now`` (the loop's clock): ``overruns_fault`` of them within one second trip SAFE_HOLD."""
        self._overruns = [t for t in self._overruns if t >= now - 1.0] + [now]
        if len(self._overruns) == self.config.safety.overruns_fault:
            self.supervisor.trip(f"{len(self._overruns)} loop overruns within 1 s: this machine cannot keep "
                                 f"{self.config.rate_hz:g} Hz now; stop other load, lower rate_hz, or set "
                                 "process.realtime_priority (docs/running-on-the-robot.md)", robot_time_s)
