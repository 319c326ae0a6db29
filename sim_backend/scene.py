"""The virtual arm in 3D, read off MuJoCo: its links' shapes and pose and its tendons' paths.

What Foxglove's 3D panel shows of a simulated run (``myod.interfaces.foxglove_messages``); ``myod
render`` draws with MuJoCo's own renderer instead.
"""

from __future__ import annotations

import mujoco
import numpy as np

from myod.backend import Scene, Shape

_KINDS = {mujoco.mjtGeom.mjGEOM_SPHERE: "sphere", mujoco.mjtGeom.mjGEOM_ELLIPSOID: "sphere",
          mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
          mujoco.mjtGeom.mjGEOM_BOX: "box"}  # planes (the floor) and meshes are left out


def _extents(kind: str, size: np.ndarray) -> tuple[float, float, float]:
    """MuJoCo's half sizes as full extents along the shape's x, y, z."""
    if kind == "sphere" and size[1] == 0:  # a sphere: one radius
        return (float(2 * size[0]),) * 3
    if kind in ("capsule", "cylinder"):  # radius, half length along z (a capsule adds its round ends)
        length = 2 * size[1] + (2 * size[0] if kind == "capsule" else 0.0)
        return float(2 * size[0]), float(2 * size[0]), float(length)
    return float(2 * size[0]), float(2 * size[1]), float(2 * size[2])


def shapes(model: mujoco.MjModel) -> tuple[Shape, ...]:
    found = []
    for g in range(model.ngeom):
        kind = _KINDS.get(mujoco.mjtGeom(model.geom_type[g]))
        if kind is None:
            continue
        body = model.body(int(model.geom_bodyid[g])).name or "world"
        found.append(Shape(body=body, kind=kind, size=_extents(kind, model.geom_size[g]),
                           position=tuple(map(float, model.geom_pos[g])),
                           quaternion=tuple(map(float, model.geom_quat[g])),
                           rgba=tuple(map(float, model.geom_rgba[g]))))
    return tuple(found)


class ArmScene:
    """Reads the scene of one model; ``tendon_ids[k]`` is the tendon of config muscle k."""

    def __init__(self, model: mujoco.MjModel, tendon_ids: np.ndarray) -> None:
        self.model, self.tendon_ids = model, np.asarray(tendon_ids)
        self.shapes = shapes(model)
        self._bodies = [(b, model.body(b).name) for b in range(1, model.nbody)]
        self._cords = [(t, model.tendon(t).name) for t in range(model.ntendon) if t not in set(self.tendon_ids)]

    def scene(self, data: mujoco.MjData) -> Scene:
        """Copies (bulk: a handful of numpy calls, not a few per body and tendon)."""
        xpos, xquat = data.xpos.copy(), data.xquat.copy()
        bodies = {name: (xpos[b], xquat[b]) for b, name in self._bodies}
        paths = _Paths(data)
        return Scene(time=float(data.time), bodies=bodies, tendons=tuple(paths.of(t) for t in self.tendon_ids),
                     shapes=self.shapes, cords={name: paths.of(t) for t, name in self._cords})


class _Paths:
    """Every tendon's path now: its points in the world frame (one row each), m; pulleys (wrap object
    -2) have no point."""

    def __init__(self, data: mujoco.MjData) -> None:
        self.points = data.wrap_xpos.reshape(-1, 3).copy()
        self.is_point = (data.wrap_obj.reshape(-1) != -2).tolist()
        self.start, self.count = data.ten_wrapadr.tolist(), data.ten_wrapnum.tolist()

    def of(self, tendon: int) -> np.ndarray:
        start = self.start[tendon]
        end = start + self.count[tendon]
        rows = [i for i in range(start, end) if self.is_point[i]]
        return self.points[start:end] if len(rows) == end - start else self.points[rows]


def tendon_ids(model: mujoco.MjModel, order: np.ndarray) -> np.ndarray:
    """The tendon each config muscle's actuator pulls (``order[k]``: the model index of config muscle k)."""
    return np.array([int(model.actuator_trnid[int(i), 0]) for i in order])
