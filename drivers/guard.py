"""``myod guard``: a small process of its own that stops the Myorobotics motor boards when the daemon
cannot (the motor-board profile only).

These boards have no timeout: they keep their last duty cycle (at least 10 s, for all the API says).
The daemon sends duty 0 on every exit it lives through, but not after SIGKILL, a freeze or a crash.
The guard listens on every bus of the config (the main one and each of ``extra_buses``) and knows the
daemon by what only the daemon sends: its heartbeat frame (``HostHeartbeat``, a sequence that must
advance), every cycle on every bus. A command frame proves nothing: another host, ``myod jog`` or a
second guard send them too. On a bus whose heartbeat has been silent for ``silence_s`` (50 ms by
default), and for any motor whose own commands have been silent that long, the guard sends duty 0,
every ``repeat_s``, until both come back. Motor commands seen while the daemon's heartbeat is silent
come from another sender: said once per episode, counted. It never sends anything but duty 0; with
duty 0 the motor drivers brake and the gearboxes hold the tendons where they are (docs/hardware.md).

It sees the others' frames but not its own (SocketCAN and socketcand do not echo a socket's frames
back to it), so its own zeros never look like a daemon alive; and they carry no heartbeat anyway.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.motorboard import MotorBoardOptions, bus_assignment, profile_protocol
from drivers.protocol import Protocol
from drivers.transport import CanTransport, open_bus
from myod.config import Config, ConfigError

log = logging.getLogger(__name__)
REPORT_EVERY_S = 60.0  # after the first take-over, one line a minute with the count, not one per episode


@dataclass
class WatchedBus:
    """One bus and what the guard knows of the daemon on it."""

    transport: CanTransport
    motors: list[int]  # config indices of the motors on this bus
    last_beat: float  # a daemon that never comes is a silence too: the guard's start counts as the last
    sequence: int | None = None
    sessions: set[int] = field(default_factory=set)
    stopping: bool = False
    foreign: int = 0  # motor commands while the daemon's heartbeat was silent


class Guard:
    def __init__(self, config: Config, transports: CanTransport | list[CanTransport], *, silence_s: float = 0.05,
                 repeat_s: float = 0.01, bus_of: list[int] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """``bus_of[k]``: the index in ``transports`` of motor k's bus; ``clock``: seconds (tests: a fake)."""
        options = config.backend_options()
        board = getattr(options, "motor_board", None) or MotorBoardOptions()
        self.protocol: Protocol = profile_protocol(config, board)
        self.names = config.muscle_names
        transports = transports if isinstance(transports, list) else [transports]
        bus_of = bus_of or [0] * len(self.names)
        self.clock = clock
        self.buses = [WatchedBus(t, [k for k, b in enumerate(bus_of) if b == i], clock())
                      for i, t in enumerate(transports)]
        self.transport = transports[0]
        self.silence_s, self.repeat_s = silence_s, repeat_s
        self.n = len(self.names)
        self.last_command = np.full(self.n, clock())  # per motor, from any sender
        self.zeroing = np.zeros(self.n, dtype=bool)  # the motors the guard is holding at duty 0 now
        self.episodes = 0  # times the guard had to take over
        self.zero_frames = 0
        self._next_zero = 0.0
        self._next_report = 0.0
        self._reported_episodes = 0

    @property
    def stopping_motors(self) -> bool:
        return bool(self.zeroing.any())

    def poll(self) -> None:
        """Read what arrived on every bus; duty 0 to the motors whose daemon (or own commands) went silent."""
        now = self.clock()
        for bus in self.buses:
            self._read(bus, now)
        silent_daemon = np.zeros(self.n, dtype=bool)
        for bus in self.buses:
            bus_silent = now - bus.last_beat > self.silence_s
            silent_daemon[bus.motors] = bus_silent
            if bus_silent != bus.stopping:
                bus.stopping = bus_silent
                if not bus_silent:
                    log.log(logging.INFO if self.episodes <= 1 else logging.DEBUG,"the daemon's heartbeat is back on %s: guard standing by", bus.transport.channel_name)
        zeroing = silent_daemon | (now - self.last_command > self.silence_s)
        if zeroing.any() and not self.zeroing.any():
            self.episodes += 1
            self._report(now, zeroing)
        self.zeroing = zeroing
        if zeroing.any() and now >= self._next_zero:
            self._next_zero = now + self.repeat_s
            for k in np.flatnonzero(zeroing):
                bus = self.buses[self._bus_index(k)]
                bus.transport.send(self.protocol.encode("MotorCommand", int(k), DutyCycle=0.0, Unused=0.0))
                self.zero_frames += 1

    def _bus_index(self, k: int) -> int:
        return next(i for i, bus in enumerate(self.buses) if k in bus.motors)

    def _read(self, bus: WatchedBus, now: float) -> None:
        for msg in bus.transport.receive():
            try:
                frame = self.protocol.decode(msg)
            except Exception:  # noqa: BLE001 - a frame the profile does not know: not the daemon's
                continue
            if frame.kind == "HostHeartbeat":
                sequence, session = int(frame.signals["Sequence"]), int(frame.signals["Session"])
                if sequence != bus.sequence:  # a sequence that does not advance is no life sign
                    bus.sequence, bus.last_beat = sequence, now
                if session not in bus.sessions:
                    bus.sessions.add(session)
                    if len(bus.sessions) > 1:
                        log.warning("a daemon of another session on %s (a second daemon, or a restart)",
                                    bus.transport.channel_name)
            elif frame.kind == "MotorCommand":
                self.last_command[frame.node] = now
                if now - bus.last_beat > self.silence_s:
                    bus.foreign += 1
                    if bus.foreign == 1 or bus.foreign % 1000 == 0:
                        log.warning("motor commands on %s (for %s) while the daemon's heartbeat is silent: another "
                                    "sender, not taken for the daemon (%d so far)", bus.transport.channel_name,
                                    self.names[frame.node], bus.foreign)

    def _report(self, now: float, zeroing: np.ndarray) -> None:
        """The first take-over in full; later ones as a count, at most once a minute (bring-up, restarts)."""
        if self.episodes == 1:
            which = "every motor" if zeroing.all() else ", ".join(self.names[k] for k in np.flatnonzero(zeroing))
            log.warning("no heartbeat or motor command from the daemon for %.0f ms: sending duty 0 to %s",
                        1000 * self.silence_s, which)
            self._next_report, self._reported_episodes = now + REPORT_EVERY_S, 1
        elif now >= self._next_report:
            log.warning("the guard took over %d more time(s) (%d in all)", self.episodes - self._reported_episodes,
                        self.episodes)
            self._next_report, self._reported_episodes = now + REPORT_EVERY_S, self.episodes

    @property
    def lost(self) -> str | None:
        return next((bus.transport.lost for bus in self.buses if bus.transport.lost is not None), None)

    def run(self, should_stop: Callable[[], bool], tick: Callable[[], None] = lambda: None,
            poll_s: float = 0.001) -> None:
        while not should_stop() and self.lost is None:  # a lost bus: exit 3, systemd restarts us
            self.poll()
            tick()
            time.sleep(poll_s)

    def close(self) -> None:
        for bus in self.buses:
            bus.transport.close()


def guard_for(config: Config, **kwargs) -> Guard:
    """A guard on every bus of a ``can`` config with profile motor-board."""
    if config.backend.name != "can" or config.backend_options().profile != "motor-board":
        raise ConfigError("backend: myod guard watches the motor-board profile of the can backend "
                          f"(got backend {config.backend.name!r}); boards speaking myod's own protocol hold by "
                          "themselves after host_timeout_ms")
    options = config.backend_options()
    transports: list[CanTransport] = []
    try:
        for interface, channel, bus_kwargs in [(options.interface, options.channel, options.bus_kwargs)] + \
                [(b.interface or options.interface, b.channel, b.bus_kwargs) for b in options.extra_buses]:
            bus = open_bus(interface, channel, options.bitrate, bus_kwargs, options.bringup_timeout_s)
            transports.append(CanTransport(bus, channel_name=channel))
    except BaseException:
        for transport in transports:
            transport.close()
        raise
    return Guard(config, transports, bus_of=bus_assignment(config, [b.muscles for b in options.extra_buses]),
                 **kwargs)
