"""The JSON messages myod publishes and records: one builder per message, shared by Zenoh and MCAP.

Each message has a ``schema`` field (``myod.state/1``, ...); docs/zenoh-api.md documents every field and
``SCHEMAS`` holds the JSON Schema written into recordings (so Foxglove can browse them).
"""

from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np

from myod.backend import Scene
from myod.events import Event
from myod.control.loop import ControlLoop
from myod.control.observer import Cycle
from myod.interfaces import wire
from myod.interfaces.foxglove_messages import FoxgloveMessages

STATE, CONTROLLER, EVENT, GROUND_TRUTH = "myod.state/1", "myod.controller/1", "myod.event/1", "myod.ground_truth/1"
SNAPSHOT = "myod.snapshot/1"
NUDGE = "myod.nudge/1"
SNAPSHOT_PERIOD_S = 1.0  # how often recordings and subscribers get what myod run --resume needs

_NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
SCHEMAS: dict[str, dict] = {
    STATE: {"type": "object", "required": ["schema", "seq", "time", "state", "muscles", "x", "y", "l", "s"],
            "properties": {"schema": {"const": STATE}, "seq": {"type": "integer"}, "time": {"type": "number"},
                           "stamp": {"type": "number"}, "state": {"type": "string"}, "reason": {"type": "string"},
                           "muscles": {"type": "array", "items": {"type": "string"}},
                           "x": _NUMBERS, "y": _NUMBERS, "l": _NUMBERS, "s": _NUMBERS, "setpoint": _NUMBERS,
                           "tension_n": _NUMBERS, "nudge": _NUMBERS, "kappa": {"type": "number"}, "tau": {"type": "number"},
                           "kappa_c": {"type": ["number", "null"]},
                           "flags": {"type": "object"}}},
    NUDGE: {"type": "object", "required": ["schema", "time", "muscles", "nudge"],
            "properties": {"schema": {"const": NUDGE}, "time": {"type": "number"},
                           "muscles": {"type": "array", "items": {"type": "string"}}, "nudge": _NUMBERS}},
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


_dumps = wire.dumps  # every message is serialised through here (a test counts the calls)


class Capture:
    """What a cycle's messages read beyond its ``Cycle`` record: the controller's matrix, the backend's
    ground truth and scene, the snapshot. This one reads them live, which is right for an observer that
    runs on the loop's own thread, before the next cycle changes them."""

    def __init__(self, loop: ControlLoop, cycle: Cycle) -> None:
        self.loop, self.cycle = loop, cycle
        self.wall_time = time.time()  # when the cycle ended: the state's ``stamp``

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(the normalised C that acts, the paper's L-bar matrix C)."""
        dep = self.loop.controller
        return dep.normalised(), dep.C

    def ground_truth(self) -> dict | None:
        return self.loop.backend.ground_truth()

    def scene(self) -> Scene | None:
        return self.loop.backend.scene()

    def snapshot(self) -> dict:
        return self.loop.snapshot(self.cycle)

    def packed_observation(self) -> np.ndarray:
        """The backend's observation after this cycle as numbers (``Observation.pack``), for a replica in
        another process."""
        return self.loop.backend.packed_observation()

    def release(self) -> None:
        """Read for the last time."""


class HandedCapture(Capture):
    """The same, copied on the loop's thread so that messages can be built on another
    (``myod.interfaces.telemetry``): the backend's ``observe`` (a simulator: a copy of its state, about
    12 us), and when due C and kappa (2 us, ``zenoh.controller_hz``) and the snapshot (once a second)."""

    def __init__(self, loop: ControlLoop, cycle: Cycle, controller_due: bool, snapshot_due: bool) -> None:
        super().__init__(loop, cycle)
        dep = loop.controller
        self._C, self._kappa = (dep.C.copy(), dep.kappa) if controller_due else (None, None)
        self._observed = loop.backend.observe()
        self._snapshot = loop.snapshot(cycle) if snapshot_due else None

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        if self._C is None:
            raise RuntimeError(f"no controller matrix was taken at cycle {self.cycle.index} (none was due)")
        return self.loop.controller.normalised(self._C, self._kappa), self._C

    def ground_truth(self) -> dict | None:
        return self._observed.ground_truth()

    def scene(self) -> Scene | None:
        return self._observed.scene()

    def snapshot(self) -> dict:
        if self._snapshot is None:
            raise RuntimeError(f"no snapshot was taken at cycle {self.cycle.index} (none was due)")
        return self._snapshot

    def packed_observation(self) -> np.ndarray:
        return self._observed.pack()

    def release(self) -> None:
        self._observed.release()


class MessageBuilder:
    """Builds the messages of one loop, each at most once per cycle: Zenoh and the recorder share one
    builder, so both carry the very same bytes (one ``seq``, the cycle's number from 1). What a message
    needs beyond the cycle record comes from the cycle's ``Capture``: handed over with it by the
    telemetry thread (``hand``), else read live."""

    def __init__(self, loop: ControlLoop, has_scene: bool | None = None) -> None:
        """``has_scene``: whether the backend has a scene (None: ask it)."""
        self.loop = loop
        self.robot = loop.config.robot
        self.muscles = loop.config.muscle_names
        self.connected = loop.connected
        self.rate_hz = loop.config.rate_hz
        self._snapshot_every = max(1, round(loop.config.rate_hz * SNAPSHOT_PERIOD_S))
        self._controller_every = max(1, round(loop.config.rate_hz / loop.config.zenoh.controller_hz))
        self._last: dict[str, tuple[object, object]] = {}
        config = loop.config
        self.foxglove = FoxgloveMessages(self.muscles, config.sensors.alpha, config.rate_hz, config.foxglove.scene_hz)
        self.has_scene = loop.backend.scene() is not None if has_scene is None else has_scene
        self._capture: Capture | None = None

    def hand(self, capture: Capture) -> None:
        """What the messages of ``capture.cycle`` read, taken when that cycle ended."""
        self._capture = capture

    def capture(self, cycle: Cycle) -> Capture:
        capture = self._capture
        if capture is None or capture.cycle.index != cycle.index:
            capture = self._capture = Capture(self.loop, cycle)
        return capture

    def _once(self, kind: str, key: object, build: Callable[[], object]):
        """The message ``kind`` for ``key`` (a cycle's number, an event), built on the first call only."""
        last = self._last.get(kind)
        if last is None or last[0] != key:
            last = self._last[kind] = (key, build())
        return last[1]

    def state(self, cycle: Cycle) -> bytes:
        return self._once("state", cycle.index, lambda: self._state(cycle))

    def vectors(self, cycle: Cycle) -> tuple[list, list, list, list, list]:
        """x, y (None where DEP gives none), l, s and the set points, rounded, for every muscle: once a
        cycle, for the state and Foxglove's muscles message."""
        def build() -> tuple[list, ...]:
            m = cycle.measurement
            y = np.full(len(self.muscles), np.nan)
            if cycle.y is not None:
                y[self.connected] = cycle.y
            # One rounding for all five vectors (numpy's per-call cost dominates at this size).
            x, y, l, s, setpoint = np.round(np.vstack([m.x, y, m.l, m.s, cycle.command.setpoint]), 5).tolist()
            return x, [None if v != v else v for v in y], l, s, setpoint
        return self._once("vectors", cycle.index, build)

    def _state(self, cycle: Cycle) -> bytes:
        m, flags = cycle.measurement, cycle.flags
        x, y, l, s, setpoint = self.vectors(cycle)
        return _dumps({
            "schema": STATE, "robot": self.robot, "seq": cycle.index + 1, "time": round(m.time, 6),
            "stamp": round(self.capture(cycle).wall_time, 6), "state": cycle.state, "reason": cycle.reason,
            "muscles": self.muscles, "connected": self.connected.tolist(),
            "x": x, "y": y, "l": l, "s": s, "setpoint": setpoint,
            "kappa": cycle.params["kappa"], "tau": cycle.params["tau"], "kappa_c": self.loop.kappa_c,
            "rate_hz": self.rate_hz,
            "overruns": cycle.overruns, "invalid_cycles": cycle.invalid_cycles,
            "flags": {"valid": m.valid.tolist(), "reflex": flags.reflex.tolist(),
                      "release_blocked": flags.release_blocked.tolist(), "over_tension": flags.over_tension.tolist()},
            "reflexes": cycle.reflexes,
            **self._tension(m.s), **self._nudge(cycle),
        })

    def nudge(self, cycle: Cycle) -> bytes | None:
        """The recording's own ``nudge`` channel: the superimposed signal of this cycle, None when there is none."""
        fields = self._nudge(cycle)
        if not fields:
            return None
        return _dumps({"schema": NUDGE, "time": round(cycle.measurement.time, 6), "muscles": self.muscles, **fields})

    def _nudge(self, cycle: Cycle) -> dict:
        """``nudge``: the signal a meta-controller superimposed on y this cycle (0 for the muscles not
        connected), only while there is one: what analyses tell apart from what DEP generated. Built once a
        cycle, for the state and the recording's own channel."""
        if cycle.nudge is None:
            return {}

        def build() -> dict:
            nudge = np.zeros(len(self.muscles))
            nudge[self.connected] = cycle.nudge
            return {"nudge": np.round(nudge, 5).tolist()}
        return self._once("nudge", cycle.index, build)

    def _tension(self, s: np.ndarray) -> dict:
        """``tension_n`` (N, 0.1 N; null where a spring has no force fit) for a backend that knows them."""
        tension = self.loop.backend.tension_n(s)
        if tension is None:
            return {}
        return {"tension_n": [None if v != v else v for v in np.round(tension, 1).tolist()]}

    def muscles_json(self, cycle: Cycle) -> bytes:
        """Foxglove's ``muscles`` topic (``myod.interfaces.foxglove_messages``)."""
        return self._once("muscles", cycle.index, lambda: self.foxglove.muscles_json(cycle, self.vectors(cycle)))

    def scene(self, cycle: Cycle) -> Scene | None:
        """The robot's 3D pose after ``cycle`` (None where the backend does not know it)."""
        return self._once("scene", cycle.index, self.capture(cycle).scene) if self.has_scene else None

    def controller(self, cycle: Cycle) -> bytes:
        """C after ``cycle`` (the controller's matrix is its own, too large to copy into every record)."""
        return self._once("controller", cycle.index, lambda: self._controller(cycle))

    def _controller(self, cycle: Cycle) -> bytes:
        time_s = cycle.measurement.time
        used, C = self.capture(cycle).matrices()  # the matrix that acts: eigenvalues on the scale of kappa
        eig = np.linalg.eigvals(used) if np.all(np.isfinite(used)) else np.array([])
        lbar = np.linalg.eigvals(C) if np.all(np.isfinite(C)) else np.array([])  # the paper's L-bar
        return _dumps({
            "schema": CONTROLLER, "robot": self.robot, "time": round(time_s, 6),
            "muscles": [n for n, c in zip(self.muscles, self.connected) if c],
            "C": np.round(used, 5).tolist(),
            "eigenvalues": [[round(float(e.real), 6), round(float(e.imag), 6)] for e in eig],
            "lbar_eigenvalues": [[round(float(e.real), 6), round(float(e.imag), 6)] for e in lbar],
        })

    def event(self, event: Event) -> bytes:
        return self._once("event", event, lambda: _dumps({
            "schema": EVENT, "robot": self.robot, "time": round(event.time, 6), "kind": event.kind,
            "message": event.message, "muscle": event.muscle, "board": event.board,
            "level": logging.getLevelName(event.level).lower()}))

    def controller_due(self, cycle: Cycle) -> bool:
        """The controller message's cycles (``zenoh.controller_hz``), on Zenoh and in recordings alike."""
        return cycle.index % self._controller_every == 0

    def snapshot_due(self, cycle: Cycle) -> bool:
        return cycle.index % self._snapshot_every == 0 and cycle.controlling

    def snapshot(self, cycle: Cycle) -> bytes:
        """Full precision (no rounding): a resumed run continues from exactly these numbers."""
        return self._once("snapshot", cycle.index,
                          lambda: _dumps({"schema": SNAPSHOT, "robot": self.robot, **self.capture(cycle).snapshot()}))

    def truth(self, cycle: Cycle) -> dict | None:
        """The simulator's ground truth after ``cycle`` as a dict; None on a real robot."""
        return self._once("truth", cycle.index, self.capture(cycle).ground_truth)

    def ground_truth(self, cycle: Cycle) -> bytes | None:
        """The same as the ``myod.ground_truth/1`` message."""
        def build() -> bytes | None:
            truth = self.truth(cycle)
            return None if truth is None else _dumps({"schema": GROUND_TRUTH, "robot": self.robot, **truth})
        return self._once("ground_truth", cycle.index, build)
