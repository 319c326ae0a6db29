"""The only path from controller output to a command.

For now it enforces what must hold whatever the controller does: set points inside the calibrated
range, finite, disconnected muscles held at their centre. The tension watchdog and the safety state
machine grow here.
"""

from __future__ import annotations

import numpy as np

from myod.backend import Command
from myod.numeric import clip


class Watchdog:
    def __init__(self, connected: np.ndarray) -> None:
        self.connected = np.asarray(connected, dtype=bool)
        self._connected_idx = np.flatnonzero(self.connected)
        self._last = np.zeros(len(self.connected))

    def hold(self) -> Command:
        """Repeat the last safe set points (used when there is no valid controller output)."""
        return Command(self._last.copy())

    def filter(self, y: np.ndarray) -> Command:
        """Controller output for the connected muscles -> set points for all muscles.

        Disconnected muscles stay at 0 (their centre); a non-finite value keeps that muscle's last set point.
        """
        setpoint = self._last.copy()
        if np.isfinite(y).all():
            setpoint[self._connected_idx] = y
        else:
            ok = np.isfinite(y)
            setpoint[self._connected_idx[ok]] = y[ok]
        clip(setpoint, -1.0, 1.0, out=setpoint)
        self._last = setpoint
        return Command(setpoint.copy())
