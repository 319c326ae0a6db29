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
from drivers.motorboard import MotorBoardBackend, MotorBoardOptions, bus_assignment, check_motor_ids
from drivers.transport import CanTransport
from myod.backend import SIM_EPOCH_S
from myod.registry import BackendEntry
from myod.config import Config, ConfigError
from sim_backend.backend import EmulatedBoardsMixin, SimOptions, VirtualArmSetup, check as check_sim_muscles
from sim_backend.motorboards import DCMotorOptions, MotorBoardEmulator

_channels = itertools.count()


class SimMotorOptions(SimOptions, DriverOptions):
    """The virtual arm's options, the driver's, the motor-board profile's, and the emulated motors'."""

    motor_board: MotorBoardOptions = Field(default_factory=MotorBoardOptions)
    motors: DCMotorOptions = Field(default_factory=DCMotorOptions)
    extra_buses: list[list[str]] = Field(default_factory=list, max_length=7, description="muscle names on each "
                                         "further virtual bus (the rest stay on the first)")


def build_emulator(config: Config, options: SimMotorOptions, setup: VirtualArmSetup,
                   bus: can.BusABC | list[can.BusABC], protocol, bus_of: list[int] | None = None) -> MotorBoardEmulator:
    """Motor boards on the virtual arm of ``setup`` (shared with ``myod sim``)."""
    from drivers.motorboard import Mechanics

    mb = options.motor_board
    return MotorBoardEmulator(setup.arm, bus, protocol, setup.order, setup.encoder_zero_m, Mechanics(mb, config.muscle_names),
                              options.motors, options.motors.spindle_radius_m or mb.winch_radius_m, mb.gear_ratio,
                              bus_of=bus_of,
                              names=config.muscle_names)


class SimMotorBackend(EmulatedBoardsMixin, MotorBoardBackend):

    def __init__(self, config: Config) -> None:
        options: SimMotorOptions = config.backend_options()  # type: ignore[assignment]
        self.setup = VirtualArmSetup(config, options)
        bus_of = bus_assignment(config, options.extra_buses)
        board_buses, transports = [], []
        for i in range(1 + len(options.extra_buses)):
            channel = f"myod-sim-motor-{next(_channels)}"
            board_buses.append(can.Bus(interface="virtual", channel=channel, receive_own_messages=False))
            host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
            transports.append(CanTransport(host_bus, channel_name=f"can{i}", can_log=options.can_log if i == 0 else None,
                                           lost_means="the motor boards keep their last duty: myod guard must stop "
                                           "them", clock=lambda: SIM_EPOCH_S + self.setup.arm.time))
        super().__init__(config, transports, options.motor_board, self.setup.calibration, bus_of=bus_of,
                         stale_after_cycles=options.stale_after_cycles, bringup_timeout_s=options.bringup_timeout_s,
                         max_length_excursion=options.max_length_excursion,
                         clock=lambda: self.setup.arm.time, session=config.seed & 0xFFFFFFFF)
        self.emulator = build_emulator(config, options, self.setup, board_buses, self.protocol, bus_of)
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



def _check(config: Config) -> None:
    check_sim_muscles(config)
    options = config.backend_options()
    check_motor_ids(config, options.motor_board)
    unknown = [f"backend.options.motors.{table}.{name}: no such muscle" for table in
               ("duty_sign", "encoder_sign", "spring_sign", "spring_offset_ticks")
               for name in getattr(options.motors, table) if name not in config.muscle_names]
    if unknown:
        raise ConfigError("\n".join(unknown))
    bus_assignment(config, options.extra_buses)
    if options.motors.status_period_s > config.period_s + 1e-12:
        # Measured: at 200 Hz with 100 Hz status the free arm's motion amplitude fell from 0.55 to 0.02.
        raise ConfigError(f"backend.options.motors.status_period_s: {options.motors.status_period_s:g} s is longer "
                          f"than the control period {config.period_s:g} s: DEP would see each sample twice "
                          "(xdot = 0 every other step) and the arm would barely move")


def _alpha_for_pretension(config: Config) -> float:
    from drivers.motorboard import alpha_for_pretension

    return alpha_for_pretension(config, config.backend_options().motor_board)


ENTRY = BackendEntry(options=SimMotorOptions, factory=SimMotorBackend, check=_check, simulates=True,
                     alpha_for_pretension=_alpha_for_pretension)
