"""The safety state machine: what state the daemon is in, why, and which operator commands it takes.

Transitions (docs/safety.md):

    INIT --first cycle--> RUNNING <--hold/resume--> PAUSED
    RUNNING, PAUSED --watchdog trip--> SAFE_HOLD          (the reason stays until clear_fault)
    any --estop--> ESTOP
    SAFE_HOLD, ESTOP, FAULT --clear_fault--> PAUSED --resume--> RUNNING
    RUNNING, PAUSED, SAFE_HOLD --no valid data for long, or the robot link lost--> FAULT

Only RUNNING steps the controller. In SAFE_HOLD, ESTOP and FAULT the set points ramp to the safe
posture (l = 0: every tendon at pretension in the neutral pose) with the tension reflex still active.

Shutdown is a latch, not a state an operator can leave: once the daemon is stopping it holds (SAFE_HOLD,
or the SAFE_HOLD, ESTOP or FAULT it was already in, with its reason) until it exits, and the only
command it still takes is estop.
"""

from __future__ import annotations

import logging

from myod.events import Event, EventLog, State

ACTIONS = ("estop", "hold", "resume", "reset", "clear_fault")


class CommandRejected(ValueError):
    """An operator command that does not apply now; the message says why. Nothing changed."""


class Supervisor:
    def __init__(self, events: EventLog, *, trips_enabled: bool = True) -> None:
        self.events = events
        self.state = State.INIT
        self.reason = ""
        self.trips_enabled = trips_enabled
        self.stopping = False  # the shutdown latch: set once, never cleared

    @property
    def controlling(self) -> bool:
        return self.state == State.RUNNING and not self.stopping

    @property
    def ramping_home(self) -> bool:
        """Set points ramp to the safe posture (SAFE_HOLD, ESTOP, FAULT, shutting down). PAUSED (the
        ``hold`` action) keeps them where they are instead."""
        return self.stopping or self.state in (State.SAFE_HOLD, State.ESTOP, State.FAULT)

    def _enter(self, state: State, reason: str, now: float, level: int = logging.INFO) -> None:
        previous, self.state, self.reason = self.state, state, reason
        self.events.add(Event(now, "state", f"{previous.value} -> {state.value}: {reason}", level=level))

    def start(self, now: float) -> None:
        if self.state == State.INIT and not self.stopping:
            self._enter(State.RUNNING, "started", now)

    def trip(self, reason: str, now: float) -> None:
        """A watchdog found something unsafe: hold (unless already holding, or trips are disabled)."""
        if self.trips_enabled and self.state in (State.INIT, State.RUNNING, State.PAUSED):
            self._enter(State.SAFE_HOLD, reason, now, logging.ERROR)

    def fail(self, reason: str, now: float, *, always: bool = False) -> None:
        """The robot cannot be controlled. ``always``: even with trips disabled (the link itself is gone);
        it is the cause, so it also replaces the reason of a FAULT already entered (no data for long)."""
        if (self.trips_enabled or always) and self.state not in (State.ESTOP, State.FAULT):
            self._enter(State.FAULT, reason, now, logging.ERROR)
        elif always and self.state == State.FAULT and self.reason != reason:
            self._enter(State.FAULT, reason, now, logging.ERROR)

    def shutdown(self, now: float) -> None:
        """The daemon is stopping: latch, and hold (an E-stop stays an E-stop; a FAULT or a trip's SAFE_HOLD
        keeps its reason, which the summary then shows)."""
        if self.stopping:
            return
        self.stopping = True
        if self.state not in (State.SAFE_HOLD, State.ESTOP, State.FAULT):
            self._enter(State.SAFE_HOLD, "shutdown", now)

    def command(self, action: str, now: float) -> str:
        """Apply an operator action or raise CommandRejected. Returns what happened."""
        if action not in ACTIONS:
            raise CommandRejected(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")
        state = self.state
        if action == "estop":
            if state != State.ESTOP:
                self._enter(State.ESTOP, "operator E-stop", now, logging.WARNING)
            return "E-stop: holding the safe posture at pretension"
        if self.stopping:
            raise CommandRejected(f"{action}: the daemon is shutting down, holding the safe posture at pretension; "
                                  "only estop is accepted")
        if action == "hold":
            if state != State.RUNNING:
                raise CommandRejected(f"hold: not running (state {state.value})")
            self._enter(State.PAUSED, "operator hold", now)
            return "paused: controller frozen, set points held"
        if action == "resume":
            if state != State.PAUSED:
                if self.ramping_home:  # the next step first: a long reason is cut at a screen's edge
                    raise CommandRejected(f"resume: clear_fault first (state {state.value}: {self.reason})")
                raise CommandRejected(f"resume: only from PAUSED (state {state.value})")
            self._enter(State.RUNNING, "operator resume", now)
            return "running"
        if action == "clear_fault":
            if not self.ramping_home:
                raise CommandRejected(f"clear_fault: nothing to clear (state {state.value})")
            self._enter(State.PAUSED, f"operator cleared: {self.reason}", now)
            return "cleared: paused, resume to run"
        return "reset"  # "reset" is carried out by the loop (C = 0); it is allowed in every state
