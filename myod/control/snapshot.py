"""Snapshots (``myod run --resume``) are untrusted input: a recording may come from another machine, be
damaged, or be written by hand. ``check_snapshot`` validates one against the config before anything is
armed, as strictly as the config itself: finite numbers, the right shapes, the watchdog's and the
tunables' bounds. A bad one is a ConfigError naming the field (``snapshot.watchdog._last[3]: ...``)."""

from __future__ import annotations

import math

from myod.config import Config, ConfigError
from myod.control import params

MAX_CYCLE = 10**12  # 317 years at 100 Hz
MAX_TIME_S = 1e10


class _Checker:
    def __init__(self) -> None:
        self.problems: list[str] = []

    def number(self, value: object, where: str, low: float = -math.inf, high: float = math.inf,
               integer: bool = False) -> None:
        ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type:
            self.problems.append(f"{where}: expected {'an integer' if integer else 'a number'}, got "
                                 f"{type(value).__name__}")
        elif not math.isfinite(value):
            self.problems.append(f"{where}: must be finite (got {value})")
        elif not low <= value <= high:
            self.problems.append(f"{where}: {value:g} is outside [{low:g}, {high:g}]")

    def vector(self, value: object, where: str, n: int, low: float = -math.inf, high: float = math.inf,
               kind: str = "number") -> None:
        if not isinstance(value, list) or len(value) != n:
            size = len(value) if isinstance(value, list) else type(value).__name__
            self.problems.append(f"{where}: expected a list of {n}, got {size}")
            return
        for i, item in enumerate(value):
            if kind == "bool":
                if not isinstance(item, bool):
                    self.problems.append(f"{where}[{i}]: expected true or false, got {item!r:.40}")
            else:
                self.number(item, f"{where}[{i}]", low, high)
            if len(self.problems) > 20:
                return

    def finite_tree(self, value: object, where: str) -> None:
        """Every number anywhere inside is finite (the simulator's own state: its shapes are checked by
        the backend's restore)."""
        if isinstance(value, dict):
            for key, item in value.items():
                self.finite_tree(item, f"{where}.{key}")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                self.finite_tree(item, f"{where}[{i}]")
        elif isinstance(value, float) and not math.isfinite(value):
            self.problems.append(f"{where}: must be finite (got {value})")


def check_snapshot(snapshot: object, config: Config) -> None:
    """Raise ConfigError naming every bad field of ``snapshot`` for ``config``; nothing is changed."""
    c = _Checker()
    if not isinstance(snapshot, dict):
        raise ConfigError(f"--resume: the snapshot is not an object (got {type(snapshot).__name__})")
    missing = [key for key in ("time", "cycle", "params", "controller", "watchdog") if key not in snapshot]
    if missing:
        raise ConfigError(f"--resume: the snapshot has no {', '.join(missing)}")
    n = len(config.muscles)
    m = sum(muscle.connected for muscle in config.muscles)
    c.number(snapshot["time"], "snapshot.time", 0.0, MAX_TIME_S)
    c.number(snapshot["cycle"], "snapshot.cycle", 0, MAX_CYCLE, integer=True)
    try:
        params.validate(snapshot["params"])
    except params.ParamError as exc:
        c.problems.append(f"snapshot.params: {exc}")
    _check_controller(c, snapshot["controller"], m)
    _check_watchdog(c, snapshot["watchdog"], n, config)
    if snapshot.get("robot") is not None:
        c.finite_tree(snapshot["robot"], "snapshot.robot")
    if c.problems:
        raise ConfigError("--resume: the snapshot is refused:\n" + "\n".join(f"  {p}" for p in c.problems[:20]))


def _check_controller(c: _Checker, state: object, m: int) -> None:
    if not isinstance(state, dict):
        c.problems.append("snapshot.controller: expected an object")
        return
    for key in ("t", "C", "Cd", "x_prev", "xdots", "xs"):
        if key not in state:
            c.problems.append(f"snapshot.controller.{key}: missing")
    if c.problems:
        return
    c.number(state["t"], "snapshot.controller.t", 0, MAX_CYCLE, integer=True)
    for key in ("C", "Cd"):
        rows = state[key]
        if not isinstance(rows, list) or len(rows) != m:
            c.problems.append(f"snapshot.controller.{key}: expected {m} rows")
            continue
        for i, row in enumerate(rows):
            c.vector(row, f"snapshot.controller.{key}[{i}]", m, -1e6, 1e6)
    if state["x_prev"] is not None:
        c.vector(state["x_prev"], "snapshot.controller.x_prev", m, -1e3, 1e3)
    for key in ("xdots", "xs"):
        if not isinstance(state[key], list):
            c.problems.append(f"snapshot.controller.{key}: expected a list")
            continue
        for i, row in enumerate(state[key]):
            c.vector(row, f"snapshot.controller.{key}[{i}]", m, -1e3, 1e3)


def _check_watchdog(c: _Checker, state: object, n: int, config: Config) -> None:
    if not isinstance(state, dict):
        c.problems.append("snapshot.watchdog: expected an object")
        return
    saved = dict(state)
    if "release_blocked" not in saved and "low_tension" in saved:  # recorded before the rename
        saved["release_blocked"] = saved["low_tension"]
    for key in ("_last", "slack_time", "reflex", "over_tension", "release_blocked", "reflex_count"):
        if key not in saved:
            c.problems.append(f"snapshot.watchdog.{key}: missing")
    if c.problems:
        return
    c.vector(saved["_last"], "snapshot.watchdog._last", n, -1.0 - config.safety.reflex_reach, 1.0)
    # A negative slack timer would silence that muscle's reflex and slack trip.
    c.vector(saved["slack_time"], "snapshot.watchdog.slack_time", n, 0.0, 1e6)
    for key in ("reflex", "over_tension", "release_blocked"):
        c.vector(saved[key], f"snapshot.watchdog.{key}", n, kind="bool")
    c.number(saved["reflex_count"], "snapshot.watchdog.reflex_count", 0, MAX_CYCLE, integer=True)
