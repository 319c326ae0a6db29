"""The tension watchdog: the only path from a desired set point to a command.

Every cycle, after the controller and before anything goes out, per muscle:

- the set point is finite, rate limited (``setpoint_rate_per_s``) and clamped to [-1, 1] (the
  calibrated range); disconnected muscles stay at 0;
- slack: a tendon whose tension is below ``slack_tension_fraction`` of pretension for longer than
  ``slack_debounce_s`` gets the tension reflex: its set point is shortened at ``reflex_rate_per_s``,
  overriding the controller, until the tension is back above twice that fraction; while its reading is
  not valid, the tendon is held where its set point is (neither pulled blind nor let go);
- low tension: a tendon below twice that fraction of pretension may not be paid out further (so no
  command makes a tendon slack in the first place);
- over-tension: while s is above ``over_tension_level`` the tendon may not be shortened further (its set
  point stops where the motor is, not where it was last told to go);
- trips for the supervisor: a tendon slack for ``slack_fault_s``, or ``slack_muscles_fault`` slack at once
  for ``slack_muscles_fault_s``.

Pure numpy on the measurement; nothing here blocks or allocates much.
"""

from __future__ import annotations

import logging

import numpy as np

from myod.backend import Command, Measurement
from myod.config import Config
from myod.events import Event, EventLog
from myod.numeric import clip


class Watchdog:
    def __init__(self, config: Config, events: EventLog | None = None) -> None:
        safety, alpha = config.safety, config.sensors.alpha
        self.enabled = safety.enabled
        self.events = events or EventLog()
        self.names = config.muscle_names
        self.connected = np.array([m.connected for m in config.muscles])
        self.dt = config.period_s
        self.safety = safety
        n = len(self.names)
        # s = -alpha is zero tension, s = 0 pretension: tension fraction f = (s + alpha) / alpha.
        self.slack_level = alpha * (safety.slack_tension_fraction - 1.0)
        self.release_level = alpha * (min(1.0, 2 * safety.slack_tension_fraction) - 1.0)
        self._margin = 0.1 * alpha  # 10 % of pretension
        self._max_step = safety.setpoint_rate_per_s * self.dt
        self._reflex_step = safety.reflex_rate_per_s * self.dt
        self._floor = -1.0 - safety.reflex_reach  # only the reflex may shorten beyond l = -1
        self._last = np.zeros(n)
        self.slack_time = np.zeros(n)
        self.reflex = np.zeros(n, dtype=bool)
        self.over_tension = np.zeros(n, dtype=bool)
        self.release_blocked = np.zeros(n, dtype=bool)
        self.reflex_count = 0
        self.slack_cycles = 0  # cycles in which any connected tendon was slack (tension zero or below threshold)

    @property
    def last(self) -> np.ndarray:
        """The set points most recently sent."""
        return self._last.copy()

    _STATE = ("_last", "slack_time", "reflex", "over_tension", "release_blocked")

    def state(self) -> dict:
        """What the next cycles depend on (set points sent, slack timers, reflexes), JSON-ready."""
        return {name: getattr(self, name).tolist() for name in self._STATE} | {"reflex_count": self.reflex_count}

    _OLD_NAMES = {"release_blocked": "low_tension"}  # snapshots recorded before the rename

    def restore(self, state: dict) -> None:
        for name in self._STATE:
            saved = state[name] if name in state or name not in self._OLD_NAMES else state[self._OLD_NAMES[name]]
            value = np.array(saved, dtype=getattr(self, name).dtype)
            if value.shape != getattr(self, name).shape:
                raise ValueError(f"watchdog state {name!r} is for {value.size} muscles, not {len(self.names)}")
            setattr(self, name, value)
        self.reflex_count = int(state["reflex_count"])

    def filter(self, target: np.ndarray, measurement: Measurement) -> tuple[Command, list[str]]:
        """Desired set points (all muscles) -> the command to send, and trip reasons (possibly none)."""
        last = self._last
        ok = np.isfinite(target)
        desired = np.where(ok, target, last)
        trips: list[str] = []
        if self.enabled:
            setpoint = last + clip(desired - last, -self._max_step, self._max_step)
            clip(setpoint, -1.0, 1.0, out=setpoint)  # the controller's range ...
            trips = self._tension(setpoint, measurement)
        else:
            setpoint = clip(desired, -1.0, 1.0)
        setpoint[~self.connected] = 0.0
        clip(setpoint, self._floor, 1.0, out=setpoint)  # ... and the reflex's, a little beyond it
        self._last = setpoint
        return Command(setpoint.copy()), trips

    def _tension(self, setpoint: np.ndarray, m: Measurement) -> list[str]:
        s, watched = m.s, m.valid & self.connected
        slack = watched & (s < self.slack_level)
        any_slack = np.count_nonzero(slack) > 0  # count_nonzero: a C call, a quarter of .any()'s cost
        self.slack_cycles += any_slack
        self.slack_time = np.where(slack, self.slack_time + self.dt, np.where(watched, 0.0, self.slack_time))
        start = ~self.reflex & (self.slack_time > self.safety.slack_debounce_s)
        stop = self.reflex & watched & (s > self.release_level)
        # With a little hysteresis, so a tendon hovering at the level does not flood the event log.
        low = watched & ((s < self.release_level) | (self.release_blocked & (s < self.release_level + self._margin)))
        over = watched & (s > self.safety.over_tension_level)
        news = (start, stop, low & ~self.release_blocked, over & ~self.over_tension)
        if np.count_nonzero(news[0] | news[1] | news[2] | news[3]):  # most cycles: nothing to tell
            self._tell(m, *news)
        self.reflex = (self.reflex | start) & ~stop
        self.release_blocked = low
        self.over_tension = over
        self._hold(setpoint, m, watched, low, over)
        return self._trips(slack, any_slack)

    def _tell(self, m: Measurement, start: np.ndarray, stop: np.ndarray, low: np.ndarray, over: np.ndarray) -> None:
        """This cycle's events, in this order: reflexes starting, ending, tendons newly blocked, newly over."""
        s = m.s
        for i in np.flatnonzero(start):
            self.reflex_count += 1
            self._event(m, "reflex", f"{self.names[i]} slack (s = {s[i]:+.3f}): taking up the tendon", i,
                        logging.WARNING)
        for i in np.flatnonzero(stop):
            self._event(m, "reflex_end", f"{self.names[i]} taut again (s = {s[i]:+.3f})", i)
        for i in np.flatnonzero(low):
            self._event(m, "release_blocked", f"{self.names[i]} losing tension (s = {s[i]:+.3f}): not paid out "
                        "further", i, logging.DEBUG)
        for i in np.flatnonzero(over):
            self._event(m, "over_tension", f"{self.names[i]} over-tension (s = {s[i]:+.3f}): no further shortening",
                        i, logging.WARNING)

    def _hold(self, setpoint: np.ndarray, m: Measurement, watched: np.ndarray, low: np.ndarray,
              over: np.ndarray) -> None:
        """The set points of tendons losing tension, slack or over-tensioned, against where the motor is."""
        reflex = self.reflex
        if np.count_nonzero(low) or np.count_nonzero(reflex):
            # Relative to where the motor is (l), not where it was told to go: it lags its set point.
            here = np.minimum(self._last, m.l)
            # Never pay out a tendon that is already losing its tension.
            setpoint[low] = np.minimum(setpoint[low], here[low])
            # Shorten a slack one, whatever the controller wanted.
            setpoint[reflex] = np.minimum(setpoint[reflex], here[reflex] - self._reflex_step)
        blind = reflex & ~watched
        if np.count_nonzero(blind):  # a slack tendon without a reading: held, neither pulled blind nor let go
            setpoint[blind] = self._last[blind]
        if np.count_nonzero(over):  # stop where the motor is: a set point already ahead of it would go on shortening
            setpoint[over] = np.maximum(setpoint[over], np.maximum(self._last, m.l)[over])

    def _trips(self, slack: np.ndarray, any_slack: bool) -> list[str]:
        trips = []
        persistent = self.slack_time >= self.safety.slack_fault_s
        if np.count_nonzero(persistent):
            trips.append(f"{', '.join(self.names[i] for i in np.flatnonzero(persistent))} slack for "
                         f"{self.safety.slack_fault_s:g} s despite the reflex")
        if any_slack:  # debounced: a vigorous swing dips several springs for a moment, which the reflexes answer
            lasting = slack & (self.slack_time >= self.safety.slack_muscles_fault_s)
            count = np.count_nonzero(lasting)
            if count >= self.safety.slack_muscles_fault:
                trips.append(f"{count} tendons slack at once: "
                             f"{', '.join(self.names[i] for i in np.flatnonzero(lasting))}")
        return trips

    def _event(self, m: Measurement, kind: str, message: str, i: int, level: int = logging.INFO) -> None:
        self.events.add(Event(m.time, kind, message, muscle=self.names[i], level=level))
