"""The daemon's states and events: what it is doing, and everything it noticed and did."""

from __future__ import annotations

import enum
import logging
from collections import deque
from dataclasses import dataclass

log = logging.getLogger("myod.events")


class State(enum.Enum):
    """INIT until the first cycle; RUNNING: DEP drives the muscles; PAUSED: the operator froze the
    controller, set points hold; SAFE_HOLD: a watchdog tripped, set points ramp to the safe posture;
    ESTOP: the operator's emergency stop, boards and set points hold the safe posture; FAULT: the robot
    cannot be controlled (no valid data at all for long), holding what can be held."""

    INIT = "INIT"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    SAFE_HOLD = "SAFE_HOLD"
    ESTOP = "ESTOP"
    FAULT = "FAULT"


@dataclass(frozen=True)
class Event:
    """Something the daemon noticed or did. ``kind`` is a stable key (clients filter on it)."""

    time: float
    kind: str
    message: str
    muscle: str | None = None
    board: int | None = None
    level: int = logging.INFO


class EventLog:
    """The latest events (bounded) plus counts per kind; every event is logged as it happens."""

    def __init__(self, keep: int = 1000) -> None:
        self.recent: deque[Event] = deque(maxlen=keep)
        self.counts: dict[str, int] = {}
        self.listeners: list = []  # callables taking an Event (telemetry); must not block

    def add(self, event: Event) -> None:
        self.recent.append(event)
        self.counts[event.kind] = self.counts.get(event.kind, 0) + 1
        log.log(event.level, "%s: %s", event.kind, event.message)
        for listener in self.listeners:
            listener(event)
