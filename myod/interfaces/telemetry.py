"""Telemetry off the control thread: the loop hands each cycle over, a thread of its own tells the world.

In real time the observers that publish and record (Zenoh, Foxglove, the MCAP recording, the status
display) run here, not on the loop's thread. The loop's share per cycle is ``on_cycle``: copy what the
messages will read and the next cycle would change (``HandedCapture``: C, the simulator's state, a
snapshot when one is due) and put it on a queue. Building and encoding happen on the telemetry thread,
mostly while the loop sleeps until its next deadline.

Dropping is allowed, delaying the loop is not: when ``capacity`` cycles already wait (the telemetry thread
cannot keep up: a slow disk, a starved machine), the cycle is dropped for every observer, counted and
reported (``dropped``, the log, the end-of-run summary); a recording then has gaps and says so. Events
are never dropped. Lockstep runs keep their observers on the loop's thread (``myod.cli.run``): nothing to
win there, and every cycle must be recorded.

The thread switches: CPython hands the GIL to a waiting thread only after ``sys.getswitchinterval()``
(5 ms by default: a whole 200 Hz period). While the telemetry thread has work the interval is
``SWITCH_INTERVAL_S``, so a loop waking from its sleep waits at most that long for it to let go; when its
queue is empty the interval is Python's again. The interval is process-wide: kept short all the time,
it made the loop lose the GIL to Zenoh's callback threads under a flood of requests (1000 a second:
72-90 % of cycles overran on the development VM, 28-56 % with the interval short only while busy).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time

from myod.control.loop import ControlLoop
from myod.control.observer import Cycle, Observer, stop_all
from myod.events import Event
from myod.interfaces.messages import HandedCapture, MessageBuilder

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.00005  # measured at 200 Hz: 5e-5 beat 2e-4 on late p99 (1.24 vs 2.29 ms) and overruns
DROP_REPORT_EVERY_S = 10.0
STOP_TIMEOUT_S = 30.0  # what waits is seconds of cycles at most; an observer stuck for ever must not keep the daemon
_STOP = object()


class Telemetry(Observer):
    """An observer of the loop that runs other observers (``add``) on its own thread."""

    def __init__(self, loop: ControlLoop, builder: MessageBuilder, capacity_s: float = 1.0) -> None:
        """``capacity_s``: how many seconds of cycles may wait before cycles are dropped."""
        self.loop, self.builder = loop, builder
        self.capacity = max(2, round(capacity_s * loop.config.rate_hz))
        self.observers: list[Observer] = []
        self.handed = 0  # cycles put on the queue (loop thread)
        self.done = 0  # cycles every observer has seen (telemetry thread)
        self.dropped = 0
        self.failures: list[tuple[Observer, BaseException]] = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._last_drop_report = -float("inf")
        self._switch_interval = sys.getswitchinterval()
        self._thread = threading.Thread(target=self._work, name="myod-telemetry", daemon=True)
        self._thread.start()

    def add(self, observer: Observer) -> None:
        """Before the run: ``observer`` hears every cycle and event, on the telemetry thread."""
        self.observers.append(observer)

    @property
    def waiting(self) -> int:
        return self.handed - self.done

    # -- the loop's thread ---------------------------------------------------------------------------
    def on_cycle(self, cycle: Cycle) -> None:
        if self.waiting >= self.capacity:
            self._drop(cycle)
            return
        builder = self.builder
        capture = HandedCapture(self.loop, cycle, builder.controller_due(cycle), builder.snapshot_due(cycle))
        self.handed += 1
        self._queue.put(capture)

    def on_event(self, event: Event) -> None:
        self._queue.put(event)

    def _drop(self, cycle: Cycle) -> None:
        self.dropped += 1
        self.loop.stats.telemetry_dropped += 1
        now = time.monotonic()
        if now - self._last_drop_report >= DROP_REPORT_EVERY_S:
            self._last_drop_report = now
            log.warning("telemetry cannot keep up: %d cycles dropped so far (cycle %d); Zenoh, Foxglove and the "
                        "recording miss them (the loop does not wait)", self.dropped, cycle.index)

    # -- the telemetry thread ------------------------------------------------------------------------
    def _work(self) -> None:
        short = min(self._switch_interval, SWITCH_INTERVAL_S)
        while True:
            if self._queue.empty():  # nothing to do: other threads switch as Python would have them
                sys.setswitchinterval(self._switch_interval)
            item = self._queue.get()
            sys.setswitchinterval(short)  # busy: the loop gets the GIL back from this thread quickly
            if item is _STOP:
                return
            if isinstance(item, Event):
                self._dispatch("on_event", item)
                continue
            try:
                self.builder.hand(item)
                self._dispatch("on_cycle", item.cycle)
            except Exception:  # noqa: BLE001 - a bug here must not end telemetry for the rest of the run
                log.exception("telemetry: cycle %d not handled", item.cycle.index)
            finally:
                item.release()  # the simulator's buffer back to its pool
                self.done += 1

    def _dispatch(self, method: str, argument: object) -> None:
        for observer in list(self.observers):
            try:
                getattr(observer, method)(argument)
            except Exception as exc:  # noqa: BLE001 - one failing observer must not silence the others
                log.exception("%s failed in %s: it gets nothing more this run", type(observer).__name__, method)
                self.observers.remove(observer)
                self.failures.append((observer, exc))

    def stop(self) -> None:
        """Let the thread finish what waits (the recording gets every cycle handed over), then stop each
        observer; the first failure (here or during the run) is raised afterwards."""
        self._queue.put(_STOP)
        self._thread.join(STOP_TIMEOUT_S)
        if self._thread.is_alive():
            log.error("telemetry: %d cycles still waiting after %g s; stopping the observers without them",
                      self.waiting, STOP_TIMEOUT_S)
        sys.setswitchinterval(self._switch_interval)
        if self.dropped:
            log.warning("telemetry dropped %d of %d cycles this run", self.dropped, self.handed + self.dropped)
        observers, self.observers = self.observers, []
        failed = [observer for observer, _ in self.failures]
        stop_all(observers + failed)
        if self.failures:
            raise self.failures[0][1]
