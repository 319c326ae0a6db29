"""The JSON messages myod publishes and records: one builder per message, shared by Zenoh and MCAP.

Each message has a ``schema`` field (``myod.state/1``, ...); docs/zenoh-api.md documents every field and
``SCHEMAS`` holds the JSON Schema written into recordings (so Foxglove can browse them).
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from myod.events import Event
from myod.loop import ControlLoop, Cycle

STATE, CONTROLLER, EVENT, GROUND_TRUTH = "myod.state/1", "myod.controller/1", "myod.event/1", "myod.ground_truth/1"
SNAPSHOT = "myod.snapshot/1"
SNAPSHOT_PERIOD_S = 1.0  # how often recordings and subscribers get what myod run --resume needs

_NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
SCHEMAS: dict[str, dict] = {
    STATE: {"type": "object", "required": ["schema", "seq", "time", "state", "muscles", "x", "y", "l", "s"],
            "properties": {"schema": {"const": STATE}, "seq": {"type": "integer"}, "time": {"type": "number"},
                           "stamp": {"type": "number"}, "state": {"type": "string"}, "reason": {"type": "string"},
                           "muscles": {"type": "array", "items": {"type": "string"}},
                           "x": _NUMBERS, "y": _NUMBERS, "l": _NUMBERS, "s": _NUMBERS, "setpoint": _NUMBERS,
                           "kappa": {"type": "number"}, "tau": {"type": "number"}, "flags": {"type": "object"}}},
    CONTROLLER: {"type": "object", "required": ["schema", "time", "muscles", "C", "eigenvalues"],
                 "properties": {"schema": {"const": CONTROLLER}, "time": {"type": "number"},
                                "C": {"type": "array", "items": _NUMBERS},
                                "eigenvalues": {"type": "array", "items": _NUMBERS},
                                "lbar_eigenvalues": {"type": "array", "items": _NUMBERS}}},
    EVENT: {"type": "object", "required": ["schema", "time", "kind", "message"],
            "properties": {"schema": {"const": EVENT}, "time": {"type": "number"}, "kind": {"type": "string"},
                           "message": {"type": "string"}, "level": {"type": "string"}}},
    GROUND_TRUTH: {"type": "object", "required": ["schema", "time"],
                   "properties": {"schema": {"const": GROUND_TRUTH}, "time": {"type": "number"},
                                  "tip_position_m": _NUMBERS, "shoulder_displacement_m": _NUMBERS,
                                  "dislocations": {"type": "integer"}}},
    SNAPSHOT: {"type": "object", "required": ["schema", "time", "cycle", "params", "controller", "watchdog"],
               "properties": {"schema": {"const": SNAPSHOT}, "time": {"type": "number"}, "cycle": {"type": "integer"},
                              "params": {"type": "object"}, "controller": {"type": "object"},
                              "watchdog": {"type": "object"}, "robot": {"type": ["object", "null"]}}},
}


class MessageBuilder:
    """Builds the messages of one loop (per-robot constants computed once)."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.robot = loop.config.robot
        self.muscles = loop.config.muscle_names
        self.connected = loop.connected
        self._seq = 0
        self._snapshot_every = max(1, round(loop.config.rate_hz * SNAPSHOT_PERIOD_S))

    def state(self, cycle: Cycle) -> str:
        loop, m, wd = self.loop, cycle.measurement, self.loop.watchdog
        self._seq += 1
        y = np.full(len(self.muscles), np.nan)
        if cycle.y is not None:
            y[self.connected] = cycle.y
        # One rounding for all five vectors (numpy's per-call cost dominates at this size).
        x, y, l, s, setpoint = np.round(np.vstack([m.x, y, m.l, m.s, cycle.command.setpoint]), 5).tolist()
        dep = loop.controller
        return json.dumps({
            "schema": STATE, "robot": self.robot, "seq": self._seq, "time": round(m.time, 6),
            "stamp": round(time.time(), 6),
            "state": loop.supervisor.state.value, "reason": loop.supervisor.reason,
            "muscles": self.muscles, "connected": self.connected.tolist(),
            "x": x, "y": [None if v != v else v for v in y], "l": l, "s": s, "setpoint": setpoint,
            "kappa": dep.kappa, "tau": dep.tau, "rate_hz": loop.config.rate_hz,
            "overruns": loop.stats.overruns, "invalid_cycles": loop.stats.invalid_cycles,
            "flags": {"valid": m.valid.tolist(), "reflex": wd.reflex.tolist(),
                      "release_blocked": wd.low_tension.tolist(), "over_tension": wd.over_tension.tolist()},
            "reflexes": wd.reflex_count,
        })

    def controller(self) -> str:
        dep = self.loop.controller
        used = dep.normalised()  # the matrix that acts; its eigenvalues are on the scale of kappa
        eig = np.linalg.eigvals(used) if np.all(np.isfinite(used)) else np.array([])
        lbar = np.linalg.eigvals(dep.C) if np.all(np.isfinite(dep.C)) else np.array([])  # the paper's L-bar
        return json.dumps({
            "schema": CONTROLLER, "robot": self.robot, "time": round(self.loop.stats.robot_time_s, 6),
            "muscles": [n for n, c in zip(self.muscles, self.connected) if c],
            "C": np.round(used, 5).tolist(),
            "eigenvalues": [[round(float(e.real), 6), round(float(e.imag), 6)] for e in eig],
            "lbar_eigenvalues": [[round(float(e.real), 6), round(float(e.imag), 6)] for e in lbar],
        })

    def event(self, event: Event) -> str:
        return json.dumps({
            "schema": EVENT, "robot": self.robot, "time": round(event.time, 6), "kind": event.kind,
            "message": event.message, "muscle": event.muscle, "board": event.board,
            "level": logging.getLevelName(event.level).lower()})

    def snapshot_due(self, cycle: Cycle) -> bool:
        return cycle.index % self._snapshot_every == 0 and self.loop.supervisor.controlling

    def snapshot(self, cycle: Cycle) -> str:
        """Full precision (no rounding): a resumed run continues from exactly these numbers."""
        return json.dumps({"schema": SNAPSHOT, "robot": self.robot, **self.loop.snapshot(cycle)})

    def ground_truth(self) -> str | None:
        truth = self.loop.backend.ground_truth()
        if truth is None:
            return None
        return json.dumps({"schema": GROUND_TRUTH, "robot": self.robot, **truth})
