"""The backend registry: a backend registers under a name with its options model, a constructor and
its capabilities, and the config selects it with ``backend.name`` (python-can's interface registry is
the model). Imports neither the config nor any backend: the built-in ones are named here as
"module:attribute" strings and imported only when used (mujoco is heavy).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from pydantic import BaseModel

if TYPE_CHECKING:
    from myod.backend import Backend

Config = Any  # a myod.config.Config; not imported, so that the config may import this module


def _no_check(config: Config) -> None:
    return None



@dataclass(frozen=True)
class BackendEntry:
    """What a backend registers: its options model, a constructor, and an optional config check
    (e.g. "the muscles match the model") that raises ``ConfigError`` naming the key."""

    options: type[BaseModel]
    factory: Callable[[Config], Backend]
    check: Callable[[Config], None] = _no_check
    drives_hardware: bool = False  # a real robot may be at the other end (config warnings say so louder)
    simulates: bool = False  # a simulated arm: scenarios (loads, post, hand) can be put into it
    describe_bringup: Callable[[Config], str | None] = lambda config: None  # what start-up waits for
    # Why a closed loop (DEP, calibrate) must not drive this robot yet, and what to do first; None: it may.
    not_ready_to_drive: Callable[[Config], str | None] = lambda config: None
    # What this machine lacks for the config (a CAN interface that is not there): myod check-config warns.
    missing_here: Callable[[Config], list[str]] = lambda config: []
    # sensors.alpha for a pretension given in newtons (sensors.pretension_n), from the springs' force fits;
    # None: this backend knows no spring's force.
    alpha_for_pretension: Callable[[Config], float] | None = None


# name -> "module:attribute" of a BackendEntry, imported only when used (mujoco is heavy).
_BUILTIN = {
    "sim": "sim_backend.backend:ENTRY",
    "sim-can": "sim_backend.sim_can:ENTRY",
    "sim-motor": "sim_backend.sim_motor:ENTRY",
    "can": "drivers.can_backend:ENTRY",
}
_registry: dict[str, BackendEntry] = {}


def register_backend(name: str, entry: BackendEntry) -> None:
    _registry[name] = entry


def backend_names() -> list[str]:
    return sorted(set(_BUILTIN) | set(_registry))


def simulator_names() -> list[str]:
    """The registered backends that simulate the arm (capability ``simulates``)."""
    return [name for name in backend_names() if backend_entry(name).simulates]


def backend_entry(name: str) -> BackendEntry:
    if name not in _registry:
        if name not in _BUILTIN:
            raise KeyError(f"unknown backend {name!r}; known: {', '.join(backend_names())}")
        module, attribute = _BUILTIN[name].split(":")
        _registry[name] = getattr(importlib.import_module(module), attribute)
    return _registry[name]


def create_backend(config: Config) -> Backend:
    return backend_entry(config.backend.name).factory(config)
