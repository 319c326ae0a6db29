"""Operator requests from other threads (Zenoh), carried out by the control loop between two cycles.

Whatever arrives, the loop pays a bounded amount per cycle for it:

- at most ``MAX_PENDING`` requests wait; one more is refused at once (``Busy``), nothing queued;
- consecutive parameter sets are merged and applied once (each was validated on its own when it was
  submitted, so the merge is valid too); consecutive repeats of one action are carried out once; all
  the requests so merged get the same reply;
- at most ``MAX_GROUPS_PER_CYCLE`` such groups are carried out per cycle, the rest wait for the next;
- ``estop`` never waits in the queue and is never refused: it is carried out first, every cycle.

After ``close(reason)`` (the daemon stops) every waiting and every new request fails with that reason.
"""

from __future__ import annotations

import threading
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field

MAX_PENDING = 64
MAX_GROUPS_PER_CYCLE = 8


class Busy(RuntimeError):
    """Too many requests are waiting; the message says so. Nothing was queued."""


@dataclass
class Group:
    """Requests carried out as one: an action (``params`` None) or merged parameter changes."""

    action: str
    params: dict[str, float] | None
    futures: list[Future] = field(default_factory=list)


class RequestQueue:
    def __init__(self, max_pending: int = MAX_PENDING) -> None:
        self.max_pending = max_pending
        self._lock = threading.Lock()
        self._groups: deque[Group] = deque()
        self._pending = 0
        self._estops: list[Future] = []
        self._closed: str | None = None
        self.refused = 0  # Busy answers so far (bench and status)

    def submit(self, action: str, params: dict[str, float] | None = None) -> Future:
        """Queue an action, or (action "params") validated parameter changes; returns the reply's future."""
        future: Future = Future()
        with self._lock:
            if self._closed is not None:
                future.set_exception(Busy(self._closed))
                return future
            if action == "estop":
                self._estops.append(future)
                return future
            if self._pending >= self.max_pending:
                self.refused += 1
                future.set_exception(Busy(f"busy: {self._pending} requests are waiting; try again"))
                return future
            last = self._groups[-1] if self._groups else None
            if last is not None and last.action == action and (params is None) == (last.params is None):
                if params is not None:
                    last.params.update(params)
            else:
                last = Group(action, dict(params) if params is not None else None)
                self._groups.append(last)
            last.futures.append(future)
            self._pending += 1
        return future

    def take(self) -> tuple[list[Future], list[Group]]:
        """For the loop: the estop requests (carry out first), then up to MAX_GROUPS_PER_CYCLE groups."""
        with self._lock:
            estops, self._estops = self._estops, []
            groups = [self._groups.popleft() for _ in range(min(MAX_GROUPS_PER_CYCLE, len(self._groups)))]
            self._pending -= sum(len(g.futures) for g in groups)
        return estops, groups

    def refuse_waiting(self, actions: tuple[str, ...], error: Exception) -> None:
        """Fail every waiting request for one of ``actions`` with ``error`` (an E-stop just took effect)."""
        with self._lock:
            refused = [g for g in self._groups if g.action in actions]
            self._groups = deque(g for g in self._groups if g.action not in actions)
            self._pending -= sum(len(g.futures) for g in refused)
        for group in refused:
            for future in group.futures:
                future.set_exception(error)

    def close(self, reason: str) -> None:
        """No more requests will be carried out: fail every waiting one, and every new one, with ``reason``."""
        with self._lock:
            self._closed = reason
            waiting = self._estops + [f for g in self._groups for f in g.futures]
            self._estops, self._groups, self._pending = [], deque(), 0
        for future in waiting:
            future.set_exception(Busy(reason))
