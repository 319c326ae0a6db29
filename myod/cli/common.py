"""What the commands share: the signal handling, bringing the robot up, the summary."""

from __future__ import annotations

import contextlib
import logging
import signal

log = logging.getLogger("myod")
EXIT_OK, EXIT_NO_ROBOT, EXIT_CONFIG, EXIT_LINK_LOST, EXIT_NEVER_DROVE, EXIT_NO_KAPPA_C = 0, 1, 2, 3, 4, 5


class Interrupted(KeyboardInterrupt):
    """A stop signal before the control loop runs: start-up ends, and what was armed is disarmed on the
    way out. A KeyboardInterrupt, so no library's ``except Exception`` swallows it."""


class Signals:
    """SIGINT, SIGTERM and SIGHUP stop myod the way a tendon robot must: they set ``stop``; the loop then
    ramps to the safe posture, and start-up ends at its next checkpoint. Only inside ``interruptible()``
    (waits for the robot) does the handler raise Interrupted at once: an exception raised while an
    extension module initialises (numpy, mujoco, pydantic-core) turns into an ImportError or a panic.
    SIGUSR1 asks for one status line in the log. A second stop signal does not cut the ramp short."""

    STOP = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.stop = False
        self.signal_name = ""
        self.running = False
        self.status_requested = False
        self._interruptible = False
        self._previous: dict = {}

    def checkpoint(self) -> None:
        """Between start-up steps: end start-up now if a stop signal came."""
        if self.stop and not self.running:
            raise Interrupted(self.signal_name)

    @contextlib.contextmanager
    def interruptible(self):
        self.checkpoint()
        self._interruptible = True
        try:
            yield
        finally:
            self._interruptible = False

    def install(self) -> None:
        for signum in self.STOP:
            self._previous[signum] = signal.signal(signum, self._on_stop)
        self._previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, self._on_status)

    def restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _on_stop(self, signum: int, frame: object) -> None:
        self.stop, self.signal_name = True, signal.Signals(signum).name
        if self._interruptible and not self.running:
            raise Interrupted(self.signal_name)

    def _on_status(self, signum: int, frame: object) -> None:
        self.status_requested = True


def require_ready_to_drive(config, command: str) -> None:
    """Refuse a closed loop on a robot its backend says is not ready (motor boards whose signs are unknown)."""
    from myod.config import ConfigError
    from myod.registry import backend_entry

    problem = backend_entry(config.backend.name).not_ready_to_drive(config)
    if problem:
        raise ConfigError(f"{command}: {problem}")


def start_robot(config, snapshot, args):
    """Bring the robot up (a ConnectionError if it does not answer) and build the loop around it.
    From here on a stop signal no longer interrupts: the loop ramps to the safe posture instead."""
    from myod.registry import create_backend
    from myod.config import ConfigError
    from myod.control.loop import ControlLoop

    backend = None
    try:
        with signals.interruptible():  # a robot that does not answer: the wait ends at a signal
            backend = create_backend(config)
        signals.running = True
        if args.lockstep and not backend.supports_lockstep:
            raise ConfigError(f"--lockstep: backend {config.backend.name!r} runs in real time only")
        loop = ControlLoop(config, backend)
        if snapshot is not None:
            resume(loop, snapshot, robot=not args.controller_only)
    except BaseException:
        if backend is not None:
            backend.close()
        raise
    return loop


def summary_figures(loop, tracker) -> dict:
    from myod.interfaces.status import summary

    figures = summary(loop, tracker)
    health = loop.backend.health()
    if health:
        figures["backend"] = health
    return figures


def resume(loop, snapshot: dict, *, robot: bool) -> None:
    """loop.restore, its errors as config errors (its event says what was restored)."""
    from myod.config import ConfigError

    try:
        loop.restore(snapshot, robot=robot)
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"--resume: the snapshot does not fit this config: {exc}") from None


def with_backend_name(config, name: str):
    """The config with another backend, validated again (its options must suit the new backend)."""
    from myod.config import parse_config

    data = config.model_dump()
    data["backend"]["name"] = name
    return parse_config(data, "--backend")


def print_summary(figures: dict) -> None:
    from myod.interfaces.status import plain

    figures = plain(figures)
    width = max(len(k) for k in figures)
    print("summary:")
    for key, value in figures.items():
        print(f"  {key:<{width}}  {value}")


@contextlib.contextmanager
def operator_tool(config, lockstep: bool, ended: str, summary: bool = True):
    """The robot brought up for a tool that drives it through the loop and watchdog (jog, check-wiring);
    afterwards waiting requests are refused, the backend closed (boards hold), the summary printed."""
    from types import SimpleNamespace

    from myod.interfaces.status import StatusTracker

    loop = start_robot(config, None, SimpleNamespace(lockstep=lockstep, controller_only=False))
    try:
        yield loop
    finally:
        loop.requests.close(ended)
        loop.backend.close()
    if summary:
        print_summary(summary_figures(loop, StatusTracker(loop, loop.backend)))


def indent(text: str) -> str:
    return "\n".join("  " + line for line in text.splitlines())


signals = Signals()
