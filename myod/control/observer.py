"""What the control loop tells the world: one immutable record per cycle, and the observer protocol.

python-can's ``Listener`` is the model: an observer is registered with the loop
(``ControlLoop.add_observer``) and gets ``on_cycle`` after every cycle, ``on_event`` for every event, and
``stop`` once when the loop's owner closes it. The record carries everything an observer may need (state
and reason, parameters, the watchdog's flags, counters), so no observer reaches into the loop. Observers
run on the loop's thread and must not block.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from myod.backend import Command, Measurement
from myod.events import Event


@dataclass(frozen=True)
class WatchdogFlags:
    """Per muscle (config order), this cycle: the reflex holds it, paying out is blocked (tension below
    the release level), over-tension stops it shortening. Copies: later cycles never change them."""

    reflex: np.ndarray
    release_blocked: np.ndarray
    over_tension: np.ndarray


@dataclass(frozen=True)
class Cycle:
    """What one cycle saw, decided and did, and the loop's state after it."""

    index: int
    measurement: Measurement
    y: np.ndarray | None  # DEP's output (connected muscles); None when the controller did not step
    command: Command  # the set points written, after the watchdog
    state: str  # the supervisor's state after the cycle (RUNNING, PAUSED, SAFE_HOLD, ...)
    reason: str  # why it is in that state ("" when running)
    controlling: bool  # the supervisor lets the controller drive (RUNNING)
    params: dict[str, float]  # the live parameters (kappa, tau, bias, r)
    flags: WatchdogFlags
    reflexes: int  # reflexes since the start
    overruns: int
    invalid_cycles: int
    nudge: np.ndarray | None = None  # the signal superimposed on y (connected muscles); None when there is none


class Observer:
    """Overridden as needed; the defaults do nothing."""

    def on_cycle(self, cycle: Cycle) -> None:
        """After every cycle, on the loop's thread."""

    def on_event(self, event: Event) -> None:
        """For every event (state changes, reflexes, parameter changes, ...), as it happens."""

    def stop(self) -> None:
        """Once, when the loop's owner closes the observers: flush, close files and sessions."""


def stop_all(observers: list[Observer]) -> None:
    """Each observer's ``stop``, even when another's fails (a recording is closed even if the Zenoh
    session will not close); the first failure is raised afterwards."""
    failure: BaseException | None = None
    for observer in observers:
        try:
            observer.stop()
        except Exception as exc:  # noqa: BLE001 - the others must still stop
            logging.getLogger(__name__).exception("stopping %s failed", type(observer).__name__)
            failure = failure or exc
    if failure is not None:
        raise failure
