"""The ``sim-motor`` backend: the motor-board profile's driver and emulated motor boards in one process.

The very driver that runs the Myorobotics motor boards (``drivers.motorboard``, with its host-side
position loops) talks over python-can's ``virtual`` bus to DC-motor boards on the virtual arm
(``sim_backend.motorboards``). ``advance`` runs them for one period, so lockstep is deterministic.
"""

from __future__ import annotations

import itertools

import can
from pydantic import Field

from drivers.can_backend import DriverOptions
from drivers.motorboard import MotorBoardBackend, MotorBoardOptions, check_motor_ids
from drivers.transport import CanTransport
from myod.backend import BackendEntry
from myod.config import Config
from sim_backend.backend import SimOptions, VirtualArmSetup, check as check_sim_muscles
from sim_backend.motorboards import DCMotorOptions, MotorBoardEmulator

_channels = itertools.count()


class SimMotorOptions(SimOptions, DriverOptions):
    """The virtual arm's options, the driver's, the motor-board profile's, and the emulated motors'."""

    motor_board: MotorBoardOptions = Field(default_factory=MotorBoardOptions)
    motors: DCMotorOptions = Field(default_factory=DCMotorOptions)


def build_emulator(config: Config, options: SimMotorOptions, setup: VirtualArmSetup, bus: can.BusABC,
                   protocol) -> MotorBoardEmulator:
    """Motor boards on the virtual arm of ``setup`` (shared with ``myod sim``)."""
    from drivers.motorboard import Mechanics

    mb = options.motor_board
    return MotorBoardEmulator(setup.arm, bus, protocol, setup.order, setup.home_m,
                              Mechanics(mb, config.muscle_names), options.motors, mb.winch_radius_m, mb.gear_ratio)


class SimMotorBackend(MotorBoardBackend):
    supports_lockstep = True

    def __init__(self, config: Config) -> None:
        options: SimMotorOptions = config.backend_options()  # type: ignore[assignment]
        self.setup = VirtualArmSetup(config, options)
        channel = f"myod-sim-motor-{next(_channels)}"
        board_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        transport = CanTransport(host_bus, can_log=options.can_log,
                                 lost_means="the motor boards keep their last duty: myod guard must stop them")
        super().__init__(config, transport, options.motor_board, self.setup.calibration,
                         stale_after_cycles=options.stale_after_cycles, bringup_timeout_s=options.bringup_timeout_s,
                         max_length_excursion=options.max_length_excursion)
        self.emulator = build_emulator(config, options, self.setup, board_bus, self.protocol)
        try:
            self.start(pump=self._pump_bringup)
        except BaseException:
            self.close()
            raise
        self.emulator.publish_status()  # the first cycle reads the start posture
        self._pump = self.emulator.process

    def _pump_bringup(self) -> None:
        self.emulator.process()
        self.emulator.publish_status()

    def advance(self, period_s: float) -> None:
        super().advance(period_s)
        self.emulator.advance(period_s)

    def ground_truth(self) -> dict:
        return self.setup.ground_truth()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.emulator.bus.shutdown()


def _check(config: Config) -> None:
    check_sim_muscles(config)
    check_motor_ids(config, config.backend_options().motor_board)


ENTRY = BackendEntry(options=SimMotorOptions, factory=SimMotorBackend, check=_check)
