"""``myod sim``: the virtual arm and its boards as a process of their own, reached over a bus.

The boards run in real time on a 1 ms tick (status goes out at the period the host configures). The
bus is either served over TCP in the socketcand protocol (default, 127.0.0.1:29536; works without any
kernel CAN support) or a real python-can interface such as SocketCAN on vcan0.
"""

from __future__ import annotations

import itertools
import logging
import time

import can
import numpy as np

from myod.config import Config, ConfigError
from myod.registry import backend_entry, simulator_names
from sim_backend.backend import SimOptions, VirtualArmSetup
from sim_backend.boards import BoardEmulator
from sim_backend.socketcand import SocketcandServer

log = logging.getLogger(__name__)
TICK_S = 0.001
_channels = itertools.count()


class SimProcess:
    def __init__(self, config: Config, *, listen: tuple[str, int] | None = ("127.0.0.1", 29536),
                 interface: str | None = None, channel: str | None = None) -> None:
        if not backend_entry(config.backend.name).simulates:
            raise ConfigError(f"backend.name: myod sim needs a virtual-arm config ({', '.join(simulator_names())}), "
                              f"got {config.backend.name!r}")
        self.profile = "motor-board" if config.backend.name == "sim-motor" else "myod"
        if self.profile == "motor-board":
            options = config.backend_options()
        else:
            options = SimOptions.model_validate({k: v for k, v in config.backend.options.items()
                                                 if k in SimOptions.model_fields})
        self.setup = VirtualArmSetup(config, options)
        self.servers: list[SocketcandServer] = []
        # Motor boards on several buses (the sim-motor option extra_buses): one TCP port each, in order.
        extra = list(getattr(options, "extra_buses", None) or []) if self.profile == "motor-board" else []
        if interface is not None:
            if extra:
                raise ConfigError("backend.options.extra_buses: myod sim serves several buses over TCP only")
            self.buses = [can.Bus(interface=interface, channel=channel)]
            self.where = f"{interface} {channel}"
        else:
            self.buses, where = [], []
            for i in range(1 + len(extra)):
                virtual = f"myod-sim-{next(_channels)}"
                self.servers.append(SocketcandServer(virtual, host=listen[0], port=listen[1] + i if listen[1] else 0,
                                                     bus_name=f"can{i}"))
                self.buses.append(self.servers[-1].boards_bus())
                host, port = self.servers[-1].address[:2]
                where.append(f"socketcand tcp {host}:{port}, bus can{i}")
            self.where = "; ".join(where)
        self.bus = self.buses[0]
        self.server = self.servers[0] if self.servers else None
        if self.profile == "motor-board":
            from drivers.motorboard import bus_assignment, profile_protocol
            from sim_backend.sim_motor import build_emulator

            self.emulator = build_emulator(config, options, self.setup, self.buses,
                                           profile_protocol(config, options.motor_board),
                                           bus_assignment(config, extra))
        else:
            bus_ids = [0] * len(self.setup.arm.muscles)
            for muscle, model_index in zip(config.muscles, self.setup.order):
                bus_ids[model_index] = muscle.id
            self.emulator = BoardEmulator(self.setup.arm, self.bus, bus_ids, self.setup.encoder_zero_m, seed=config.seed)
        self.tips: list[list[float]] = []
        self.config_ids = [m.id for m in config.muscles]
        self.muscle_names = config.muscle_names

    def run(self, should_stop=lambda: False, duration_s: float | None = None, power_on_after_s: float = 0.0) -> None:
        """Real time until ``should_stop()`` or ``duration_s``: 1 ms ticks on absolute deadlines.
        ``power_on_after_s``: the bus is there at once, the boards only after this long (powered after the
        PC): until then nothing answers, and what the host sent meanwhile is lost, as on a real bus."""
        for server in self.servers:
            server.start()
        powered = time.monotonic() + power_on_after_s
        while time.monotonic() < powered and not should_stop():
            time.sleep(0.01)
        if power_on_after_s:
            log.info("boards powered on after %.1f s", power_on_after_s)
        for bus in self.emulator.buses:  # frames sent to boards that were off
            while bus.recv(timeout=0) is not None:
                pass
        if self.profile == "myod":
            self.emulator.start()
        start = deadline = time.monotonic()
        ticks = 0
        while not should_stop() and (duration_s is None or ticks * TICK_S < duration_s):
            self.emulator.advance(TICK_S)
            ticks += 1
            if ticks % 100 == 0:
                self.tips.append(self.setup.ground_truth()["tip_position_m"])
            deadline += TICK_S
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # fell far behind (machine stalled): resynchronise, do not burst
                deadline = time.monotonic()
        log.info("virtual arm stopped after %.1f s", time.monotonic() - start)

    def take_off_stand(self) -> None:
        """The arm leaves its calibration stand now (``myod sim``: SIGUSR1)."""
        arm = self.setup.arm
        if arm.on_stand:
            arm.stand_until_s = arm.time
            log.info("the arm is taken off its stand at t = %.2f s", arm.time)
        else:
            log.info("SIGUSR1: the arm is not on its stand")

    def unplug(self, muscles: list[int]) -> None:
        """Boards that send nothing (config muscle indices): the motor board of each (motor-board profile),
        or the board that carries it (myod's profile)."""
        for k in muscles:
            if self.profile == "motor-board":
                self.emulator.unplugged.add(k)
            else:
                from drivers.protocol import board_of

                self.emulator.faults.silent_boards.add(board_of(self.config_ids[k]))

    def inject(self, faults: list[tuple[int, str, float, float]]) -> None:
        """Board faults (muscle index, kind, start s, duration s) for the host side to catch (motor-board
        profile; ``sim_backend.motorboards.InjectedFault``)."""
        from sim_backend.motorboards import InjectedFault

        if not faults:
            return
        if self.profile != "motor-board":
            raise ConfigError("--fault: only the motor-board profile's boards (a sim-motor config) take faults")
        self.emulator.injected += [InjectedFault(*fault) for fault in faults]

    def boards_summary(self) -> dict:
        """The emulated boards at the end: each board's state (myod's protocol), or the motors' duties and
        the longest command silence (motor-board profile)."""
        if self.profile == "motor-board":
            faults = {f"{self.muscle_names[f.muscle]}:{f.kind}": f.report() for f in self.emulator.injected}
            return self.emulator.summary() | ({"faults": faults} if faults else {})
        from drivers.protocol import STATE_NAMES

        return {"boards": {b.index: {"state": STATE_NAMES[b.state], "latched": b.latched}
                           for b in self.emulator.boards}}

    def summary(self) -> dict:
        """What ``myod sim`` prints at the end: the hand's motion, dislocations, the boards."""
        return {"tip_motion_std_m": self.tip_motion_std_m(), "dislocations": self.setup.arm.dislocations,
                **self.boards_summary()}

    def tip_motion_std_m(self) -> float | None:
        if len(self.tips) < 2:
            return None
        return float(np.linalg.norm(np.std(np.array(self.tips), axis=0)))

    def close(self) -> None:
        for server in self.servers:
            server.stop()
        for bus in self.buses:
            bus.shutdown()
