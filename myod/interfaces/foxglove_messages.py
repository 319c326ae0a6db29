"""What Foxglove shows of a run, in its well-known schemas: the same bytes in recordings and live.

Topics under ``myod/<robot>/``:

- ``tf`` (``foxglove.FrameTransforms``): every link's pose in the ``world`` frame;
- ``scene`` (``foxglove.SceneUpdate``): the links' shapes, frame-locked to their links (re-sent once a
  second, for a panel opened late), the tendons as lines coloured by tension (``tension_rgba``), in
  config order, then any other string (a pendulum's) in grey;
- ``muscles`` (JSON): x, y, l, s and the set point keyed by muscle name, every cycle, for plots that
  read ``.biceps.s`` and not ``.s[3]``;
- ``log`` (``foxglove.Log``): the events.

Only a backend that knows its pose (the simulators) has ``tf`` and ``scene``; docs/foxglove.md.
"""

from __future__ import annotations

import json
import logging
from typing import Iterator

import numpy as np
from foxglove import Schema
from foxglove import messages as fm

from myod.backend import Scene, Shape
from myod.control.observer import Cycle
from myod.events import Event
from myod.interfaces import wire

MUSCLES_SCHEMA = Schema(name="myod.muscles/1", encoding="jsonschema", data=json.dumps({
    "type": "object", "required": ["time", "state"],
    "properties": {"time": {"type": "number"}, "state": {"type": "string"}},
    "additionalProperties": {"type": "object", "properties": {
        k: {"type": ["number", "null"]} for k in ("x", "y", "l", "s", "setpoint")}}}).encode())
SHAPES_EVERY_S = 1.0
_LEVELS = {logging.DEBUG: fm.LogLevel.Debug, logging.INFO: fm.LogLevel.Info, logging.WARNING: fm.LogLevel.Warning,
           logging.ERROR: fm.LogLevel.Error, logging.CRITICAL: fm.LogLevel.Fatal}

# topic (after myod/<robot>/): its schema and message encoding
TOPICS: dict[str, tuple[Schema, str]] = {
    "tf": (fm.FrameTransforms.get_schema(), "protobuf"), "scene": (fm.SceneUpdate.get_schema(), "protobuf"),
    "muscles": (MUSCLES_SCHEMA, "json"), "log": (fm.Log.get_schema(), "protobuf"),
}
Message = tuple[str, bytes]  # a topic of TOPICS and the payload


def tension_rgba(s: float, alpha: float) -> tuple[float, float, float, float]:
    """A tendon's colour by its spring s (in [-alpha, 1 - alpha]): blue when slack, green at pretension
    (s = 0), through yellow to red at the spring's full scale."""
    if not s == s:  # no reading
        return 0.5, 0.5, 0.5, 1.0
    if s <= 0:
        k = min(1.0, -s / alpha)
        return 0.1, 0.8 * (1 - k) + 0.2 * k, 0.2 * (1 - k) + 1.0 * k, 1.0
    k = min(1.0, s / (1 - alpha))
    return 0.1 + 0.9 * min(1.0, 2 * k), 0.8 * min(1.0, 2 * (1 - k)), 0.2 * (1 - k), 1.0


def _timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _vector(v) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quaternion(wxyz) -> fm.Quaternion:
    """MuJoCo's (w, x, y, z) as Foxglove's quaternion."""
    return fm.Quaternion(x=float(wxyz[1]), y=float(wxyz[2]), z=float(wxyz[3]), w=float(wxyz[0]))


def _pose(position, quaternion_wxyz) -> fm.Pose:
    return fm.Pose(position=_vector(position), orientation=_quaternion(quaternion_wxyz))


def _primitives(shape: Shape) -> dict[str, list]:
    """A shape as Foxglove primitives (a capsule: a cylinder and two spheres)."""
    pose, (sx, sy, sz) = _pose(shape.position, shape.quaternion), shape.size
    colour = fm.Color(r=shape.rgba[0], g=shape.rgba[1], b=shape.rgba[2], a=shape.rgba[3])
    if shape.kind == "box":
        return {"cubes": [fm.CubePrimitive(pose=pose, size=fm.Vector3(x=sx, y=sy, z=sz), color=colour)]}
    if shape.kind == "sphere":
        return {"spheres": [fm.SpherePrimitive(pose=pose, size=fm.Vector3(x=sx, y=sy, z=sz), color=colour)]}
    length = sz - sx if shape.kind == "capsule" else sz
    found = {"cylinders": [fm.CylinderPrimitive(pose=pose, size=fm.Vector3(x=sx, y=sy, z=length), bottom_scale=1.0,
                                                top_scale=1.0, color=colour)]}
    if shape.kind == "capsule":
        w, x, y, z = shape.quaternion
        axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])  # the local z
        ends = [np.asarray(shape.position) + sign * 0.5 * length * axis for sign in (-1, 1)]
        found["spheres"] = [fm.SpherePrimitive(pose=_pose(end, shape.quaternion), size=fm.Vector3(x=sx, y=sx, z=sx),
                                               color=colour) for end in ends]
    return found


class FoxgloveMessages:
    """Builds the Foxglove messages of one loop; the recorder and the live server each own one and
    pass the epoch nanoseconds of the cycle's time."""

    def __init__(self, muscles: list[str], alpha: float, rate_hz: float, scene_hz: float) -> None:
        self.muscles, self.alpha = muscles, alpha
        self._scene_every = max(1, round(rate_hz / scene_hz))
        self._shapes_every = max(1, round(rate_hz * SHAPES_EVERY_S))

    def muscles_json(self, cycle: Cycle, vectors: tuple[list, list, list, list, list]) -> bytes:
        """``vectors``: x, y, l, s and the set points as the state message has them (``MessageBuilder``)."""
        x, y, l, s, setpoint = vectors
        message: dict = {"time": round(cycle.measurement.time, 6), "state": cycle.state}
        for k, name in enumerate(self.muscles):
            message[name] = {"x": x[k], "y": y[k], "l": l[k], "s": s[k], "setpoint": setpoint[k]}
        return wire.dumps(message)

    def scene_due(self, cycle: Cycle) -> bool:
        return cycle.index % self._scene_every == 0

    def scene(self, cycle: Cycle, scene: Scene, ns: int) -> Iterator[Message]:
        """``tf`` and ``scene`` for a cycle where ``scene_due``."""
        stamp = _timestamp(ns)
        yield "tf", fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=name,
                              translation=_vector(p), rotation=_quaternion(q))
            for name, (p, q) in scene.bodies.items()]).encode()
        entities = [self._tendons(cycle, scene, stamp)]
        if cycle.index % self._shapes_every == 0:
            entities += self._links(scene, stamp)
        yield "scene", fm.SceneUpdate(entities=entities).encode()

    def _tendons(self, cycle: Cycle, scene: Scene, stamp: fm.Timestamp) -> fm.SceneEntity:
        s = cycle.measurement.s
        origin = _pose((0, 0, 0), (1, 0, 0, 0))
        lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.006, pose=origin,
                                  points=[fm.Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in path],
                                  color=fm.Color(**dict(zip("rgba", tension_rgba(float(s[k]), self.alpha)))))
                 for k, path in enumerate(scene.tendons)]
        grey = fm.Color(r=0.6, g=0.6, b=0.6, a=1.0)
        lines += [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.003, pose=origin, color=grey,
                                   points=[fm.Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in path])
                  for path in scene.cords.values()]
        names = [fm.KeyValuePair(key=f"line {k}", value=name)
                 for k, name in enumerate([*self.muscles, *scene.cords])]
        return fm.SceneEntity(timestamp=stamp, frame_id="world", id="tendons", lines=lines, metadata=names)

    @staticmethod
    def _links(scene: Scene, stamp: fm.Timestamp) -> list[fm.SceneEntity]:
        by_body: dict[str, dict[str, list]] = {}
        for shape in scene.shapes:
            for kind, primitives in _primitives(shape).items():
                by_body.setdefault(shape.body, {}).setdefault(kind, []).extend(primitives)
        return [fm.SceneEntity(timestamp=stamp, frame_id=body, id=f"link/{body}", frame_locked=True, **primitives)
                for body, primitives in by_body.items()]

    @staticmethod
    def log(event: Event, ns: int) -> Message:
        where = " ".join(f"{k} {v}" for k, v in (("muscle", event.muscle), ("board", event.board)) if v is not None)
        return "log", fm.Log(
            timestamp=_timestamp(ns), level=_LEVELS.get(event.level, fm.LogLevel.Info), name=event.kind,
            message=event.message + (f" ({where})" if where else "")).encode()
