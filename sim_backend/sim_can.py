"""The ``sim-can`` backend: the CAN driver and the emulated boards in one process, on a virtual bus.

The very driver that runs the robot talks to the virtual arm's boards over python-can's ``virtual``
interface. ``advance`` runs the boards (and so the physics) for one period, so real time and lockstep
both work and lockstep stays deterministic: frames cross the virtual bus synchronously.
"""

from __future__ import annotations

import itertools

import can

from drivers.can_backend import CanBackend, DriverOptions
from myod.backend import SIM_EPOCH_S
from myod.registry import BackendEntry
from myod.config import Config
from sim_backend.backend import EmulatedBoardsMixin, SimOptions, VirtualArmSetup, check as check_sim_muscles
from sim_backend.boards import BoardEmulator

_channels = itertools.count()


class SimCanOptions(SimOptions, DriverOptions):
    """The virtual arm's options and the driver's."""


class SimCanBackend(EmulatedBoardsMixin, CanBackend):

    def __init__(self, config: Config) -> None:
        options: SimCanOptions = config.backend_options()  # type: ignore[assignment]
        self.setup = VirtualArmSetup(config, options)
        channel = f"myod-sim-can-{next(_channels)}"
        board_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        host_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        arm = self.setup.arm
        bus_ids = [0] * len(arm.muscles)
        for muscle, model_index in zip(config.muscles, self.setup.order):
            bus_ids[model_index] = muscle.id
        self.emulator = BoardEmulator(arm, board_bus, bus_ids, self.setup.encoder_zero_m, seed=config.seed)
        super().__init__(config, bus=host_bus, options=options, calibration=self.setup.calibration,
                         log_clock=lambda: SIM_EPOCH_S + arm.time)
        self.emulator.start()
        try:
            self.start(pump=self.emulator.process)
        except BaseException:
            self.close()
            raise
        self.emulator.publish_status()  # the first cycle reads the start posture, as ``sim`` does


def _check(config: Config) -> None:
    check_sim_muscles(config)
    from drivers.can_backend import check_driver

    check_driver(config)


ENTRY = BackendEntry(options=SimCanOptions, factory=SimCanBackend, check=_check, simulates=True)
