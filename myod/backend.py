"""The small surface every backend implements: ``Backend``, ``Measurement``, ``Command``.

Modelled on python-can's BusABC: the loop only ever sees ``Backend``. Which backend runs is chosen by
name in ``myod.registry``; hardware (``drivers``) and simulation (``sim_backend``) plug in the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

# Simulated time 0 as an epoch time, in recordings and CAN traffic logs: 2000-01-01T00:00:00Z. Simulated
# runs reproduce their logs exactly, and no tool mistakes them for today's.
SIM_EPOCH_S = 946_684_800.0


@dataclass(frozen=True)
class Measurement:
    """One cycle's sensors for every muscle (config order), already normalised by the calibration.

    l: tendon length in [-1, 1]; s: spring in [-alpha, 1 - alpha] (0 = pretension, -alpha = slack);
    x = l + beta * s, the controller's input. ``valid`` is False where a reading is missing or stale.
    """

    time: float
    l: np.ndarray
    s: np.ndarray
    x: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class Shape:
    """One solid of a robot's body, fixed to a link: for 3D views (Foxglove, ``myod render``)."""

    body: str
    kind: str  # "box", "sphere", "cylinder" or "capsule" (a cylinder with round ends), along the local z
    size: tuple[float, float, float]  # full extents along the shape's own x, y, z, m
    position: tuple[float, float, float]  # in the body's frame, m
    quaternion: tuple[float, float, float, float]  # in the body's frame, (w, x, y, z)
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Scene:
    """Where a robot's links and tendons are now, for 3D views; only a backend that knows its pose has one.

    ``bodies``: each link's world position (m) and orientation (w, x, y, z); ``tendons``: each muscle's
    path (config order) as points in the world frame, m; ``cords``: other strings by name (a pendulum's);
    ``shapes``: what the links look like (static).
    """

    time: float
    bodies: dict[str, tuple[np.ndarray, np.ndarray]]
    tendons: tuple[np.ndarray, ...]
    shapes: tuple[Shape, ...]
    cords: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Command:
    """Normalised tendon set points in [-1, 1] for every muscle (config order)."""

    setpoint: np.ndarray


class Observation:
    """What ``ground_truth`` and ``scene`` say after one cycle, taken on the loop's thread and read on
    another (``myod.interfaces.telemetry``). This default asks the backend at once; simulators copy their
    state instead (microseconds) and build both only when asked."""

    def __init__(self, backend: "Backend") -> None:
        self._truth, self._scene = backend.ground_truth(), backend.scene()

    def ground_truth(self) -> dict | None:
        return self._truth

    def scene(self) -> Scene | None:
        return self._scene

    def release(self) -> None:
        """Read for the last time: whatever it holds may be reused."""

    def pack(self) -> np.ndarray:
        """What this observation holds as numbers, for a ``Replica`` in another process (the recording's:
        ``myod.interfaces.record_process``). This default holds nothing: it is for backends with neither
        ground truth nor scene (hardware), whose replica is the default ``Replica``."""
        return _NOTHING


_NOTHING = np.zeros(0)


class Replica:
    """A backend's observations rebuilt in another process from ``Observation.pack``: its ground truth
    and scene there, byte for byte what the backend's own would say. Picklable (it crosses to the
    process); ``start`` builds what it needs there. This default is the robot with neither (hardware)."""

    def start(self) -> None:
        """In the other process, once, before the first ``observation``."""

    def observation(self, packed: np.ndarray) -> Observation:
        return _EMPTY_OBSERVATION

    @property
    def has_scene(self) -> bool:
        return False


class _Empty(Observation):
    def __init__(self) -> None:
        self._truth, self._scene = None, None


_EMPTY_OBSERVATION = _Empty()


class Backend(ABC):
    """A robot, real or simulated, as the control loop sees it."""

    #: True when ``advance`` moves the robot's own time (simulators): lockstep is possible.
    supports_lockstep: bool = False
    supports_snapshot: bool = False  # simulators whose whole state snapshot()/restore() can carry
    #: Cycles after clear_fault during which faults() may still list what the robot is busy clearing
    #: (boards re-arming) without tripping again; 0 where clearing takes effect at once.
    clear_grace_cycles: int = 0

    @abstractmethod
    def read(self) -> Measurement:
        """The latest sensors. Never blocks longer than a small fraction of a control period."""

    @abstractmethod
    def write(self, command: Command) -> None:
        """Send set points. Must not block the loop."""

    def begin(self) -> None:
        """Called once, right before the first cycle, when everything else is built: arm what will be
        driven (myod's boards start their host timeout when armed, so arming comes last). May wait for
        the boards; raises ConnectionError if they do not arm."""

    def advance(self, period_s: float) -> None:
        """Let one control period of robot time pass. Hardware: time passes by itself, nothing to do."""

    def idle(self, until: float, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        """Real time, between two cycles: wait until ``until`` on ``clock``. Boards that report faster than
        the loop reads may have their frames taken in meanwhile, so that the next read finds only the
        newest few waiting (a fresher sample, a shorter read)."""
        sleep(max(0.0, until - clock()))

    def ground_truth(self) -> dict | None:
        """What only a simulator knows (pose, shoulder displacement); None on hardware."""
        return None

    def scene(self) -> Scene | None:
        """The links' and tendons' pose now, for 3D views (the simulators); None where the pose is not
        measured (the real arm has no joint sensors)."""
        return None

    def observe(self) -> Observation:
        """``ground_truth`` and ``scene`` as of now, to be read later on another thread. Called on the loop's
        thread every cycle while telemetry runs on its own thread: must be cheap."""
        return Observation(self)

    def packed_observation(self) -> np.ndarray:
        """``observe().pack()`` as of now, on the loop's thread (simulators pack their live state, without
        the copy ``observe`` makes for another thread)."""
        observation = self.observe()
        try:
            return observation.pack()
        finally:
            observation.release()

    def replica(self) -> Replica | None:
        """What rebuilds this backend's observations in another process (``Replica``); None where that
        is not possible, and the recording stays in the daemon's process. This default suits a backend
        with no ground truth and no scene (hardware)."""
        if self.ground_truth() is None and self.scene() is None:
            return Replica()
        return None

    def tension_n(self, s: np.ndarray) -> np.ndarray | None:
        """Each spring's tension in newtons from its normalised reading ``s`` (config order), where the
        robot's springs have a force fit (NaN for the others); None where none has. Pure: the telemetry
        thread calls it, off the loop."""
        return None

    def snapshot(self) -> dict | None:
        """The robot's own state, JSON-ready, for ``myod run --resume``; None unless ``supports_snapshot``."""
        return None

    def restore(self, snapshot: dict) -> None:
        """Put the robot back into a ``snapshot()`` state (only where ``supports_snapshot``)."""
        raise NotImplementedError(f"{type(self).__name__} cannot restore a physical state")

    def faults(self) -> list[str]:
        """Conditions that must stop the controller, as sentences naming board or muscle (cheap: called
        every cycle). Empty when all is well."""
        return []

    def link_lost(self) -> str | None:
        """Why the robot can no longer be reached at all (the bus or socket itself failed), else None.
        The loop then enters FAULT and ends the run (``myod run`` exits 3)."""
        return None

    def estop(self) -> None:
        """Tell the robot itself to hold (boards: E-stop frame). The loop holds its set points anyway."""

    def clear_faults(self) -> None:
        """Operator cleared the faults: clear what the robot latched and let it follow set points again."""

    def health(self) -> dict:
        """Counters and flags worth reporting (rejected frames, board states); empty if none."""
        return {}

    def close(self) -> None:
        """Release the bus or the simulator."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
