"""``myod guard``: a small process of its own that stops the Myorobotics motor boards when the daemon
cannot (the motor-board profile only).

These boards have no timeout: they keep their last duty cycle for ever. The daemon sends duty 0 on
every exit it lives through, but not after SIGKILL, a hang or a crash. The guard listens on the same
bus; when the daemon's command frames stop for longer than ``silence_s`` (50 ms by default) it sends
duty 0 to every motor, every ``repeat_s``, until they come back, and says so in the journal. With duty
0 the motor drivers brake and the gearboxes hold the tendons where they are (they creep out slowly
under high spring load: see docs/hardware.md). It never sends anything but duty 0.

It sees the daemon's frames but not its own (SocketCAN and socketcand do not echo a socket's frames
back to it), so its own zeros never look like a daemon alive.
"""

from __future__ import annotations

import logging
import time
from typing import Callable



from drivers.motorboard import MotorBoardOptions, profile_protocol
from drivers.transport import CanTransport, open_bus
from myod.config import Config, ConfigError

log = logging.getLogger(__name__)


class Guard:
    def __init__(self, config: Config, transport: CanTransport, *, silence_s: float = 0.05,
                 repeat_s: float = 0.01) -> None:
        options = config.backend_options()
        self.protocol = profile_protocol(config, getattr(options, "motor_board", None) or MotorBoardOptions())
        self.transport, self.silence_s, self.repeat_s = transport, silence_s, repeat_s
        self.n = len(config.muscles)
        self.last_command = time.monotonic()  # a daemon that never comes is a silence too
        self.stopping_motors = False
        self.episodes = 0  # times the guard had to take over
        self.zero_frames = 0
        self._next_zero = 0.0

    def poll(self) -> None:
        """Read what arrived; send duty 0 to every motor if the daemon has been silent for too long."""
        now = time.monotonic()
        for msg in self.transport.receive():
            try:
                frame = self.protocol.decode(msg)
            except Exception:  # noqa: BLE001 - a frame the profile does not know: not the daemon's
                continue
            if frame.kind == "MotorCommand":
                self.last_command = now
        silent = now - self.last_command > self.silence_s
        if silent and not self.stopping_motors:
            self.stopping_motors, self.episodes = True, self.episodes + 1
            log.warning("no motor command from the daemon for %.0f ms: sending duty 0 to every motor",
                        1000 * (now - self.last_command))
        elif not silent and self.stopping_motors:
            self.stopping_motors = False
            log.info("the daemon commands the motors again: guard standing by")
        if self.stopping_motors and now >= self._next_zero:
            self._next_zero = now + self.repeat_s
            for k in range(self.n):
                self.transport.send(self.protocol.encode("MotorCommand", k, DutyCycle=0.0, Unused=0.0))
            self.zero_frames += self.n

    def run(self, should_stop: Callable[[], bool], tick: Callable[[], None] = lambda: None,
            poll_s: float = 0.001) -> None:
        while not should_stop() and self.transport.lost is None:  # a lost bus: exit 3, systemd restarts us
            self.poll()
            tick()
            time.sleep(poll_s)


def guard_for(config: Config, **kwargs) -> Guard:
    """A guard on the bus of a ``can`` config with profile motor-board."""
    if config.backend.name != "can" or config.backend_options().profile != "motor-board":
        raise ConfigError("backend: myod guard watches the motor-board profile of the can backend "
                          f"(got backend {config.backend.name!r}); boards speaking myod's own protocol hold by "
                          "themselves after host_timeout_ms")
    options = config.backend_options()
    bus = open_bus(options.interface, options.channel, options.bitrate, options.bus_kwargs, options.bringup_timeout_s)
    return Guard(config, CanTransport(bus, channel_name=options.channel), **kwargs)



