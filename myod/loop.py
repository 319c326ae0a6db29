"""The control loop: read -> DEP -> watchdog -> write, at a fixed rate or in lockstep.

Real time: cycles start on absolute monotonic deadlines t0 + k*period, so timing errors never
accumulate; a cycle that ends after the next deadline counts as an overrun and the missed deadlines
are skipped (no catch-up bursts). Lockstep: the backend advances exactly one period per cycle, as
fast as the CPU allows; with the same seed a run reproduces bit for bit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from myod.backend import Backend, Command, Measurement
from myod.config import Config
from myod.dep import DEP
from myod.watchdog import Watchdog


def make_controller(config: Config) -> DEP:
    n = sum(m.connected for m in config.muscles)
    d = config.dep
    return DEP(n, n, kappa=d.kappa, tau=d.tau, theta=d.theta, r=d.r, lam=d.lam, bias=d.bias,
               period=d.periodicity.period_steps if d.periodicity.enabled else None)


@dataclass
class LoopStats:
    """Running figures for the live status and the end-of-run summary (cheap to update)."""

    steps: int = 0
    overruns: int = 0
    invalid_cycles: int = 0
    slack_cycles: int = 0
    wall_s: float = 0.0
    robot_time_s: float = 0.0
    _x_sum: np.ndarray | None = field(default=None, repr=False)
    _x_sumsq: np.ndarray | None = field(default=None, repr=False)

    def add(self, x: np.ndarray, any_slack: bool) -> None:
        if self._x_sum is None:
            self._x_sum, self._x_sumsq = np.zeros_like(x), np.zeros_like(x)
        self._x_sum += x
        self._x_sumsq += x * x
        self.slack_cycles += any_slack
        self.steps += 1

    @property
    def motion_amplitude(self) -> float:
        """Standard deviation of the sensors x over the run, averaged over muscles."""
        if not self.steps or self._x_sum is None:
            return 0.0
        mean = self._x_sum / self.steps
        return float(np.mean(np.sqrt(np.maximum(self._x_sumsq / self.steps - mean * mean, 0.0))))

    @property
    def slack_fraction(self) -> float:
        return self.slack_cycles / self.steps if self.steps else 0.0


@dataclass(frozen=True)
class Cycle:
    """What one cycle saw and did; handed to observers (status, later telemetry and recording)."""

    index: int
    measurement: Measurement
    y: np.ndarray | None
    command: Command


class ControlLoop:
    def __init__(self, config: Config, backend: Backend, controller: DEP | None = None) -> None:
        self.config = config
        self.backend = backend
        self.controller = controller or make_controller(config)
        self.connected = np.array([m.connected for m in config.muscles])
        self._connected_idx = np.flatnonzero(self.connected)
        self.watchdog = Watchdog(self.connected)
        self.period_s = config.period_s
        self.stats = LoopStats()
        self._slack_level = -config.sensors.alpha

    def step(self) -> Cycle:
        """One control cycle. Invalid or non-finite sensors: hold the last set points, skip learning."""
        measurement = self.backend.read()
        x = measurement.x[self._connected_idx]
        y = None
        if measurement.valid.all():
            try:
                y = self.controller.step(x)  # rejects non-finite x, changing nothing
            except ValueError:
                pass
        if y is None:
            self.stats.invalid_cycles += 1
            command = self.watchdog.hold()
        else:
            command = self.watchdog.filter(y)
        self.backend.write(command)
        self.backend.advance(self.period_s)
        any_slack = bool((measurement.s[self._connected_idx] <= self._slack_level).any())
        self.stats.add(measurement.x, any_slack)
        self.stats.robot_time_s = measurement.time
        return Cycle(self.stats.steps - 1, measurement, y, command)

    def run(
        self,
        *,
        duration_s: float | None = None,
        lockstep: bool = False,
        should_stop: Callable[[], bool] = lambda: False,
        on_cycle: Callable[[Cycle], None] | None = None,
    ) -> LoopStats:
        """Run until ``duration_s`` of robot time has passed (None: forever) or ``should_stop()``."""
        if lockstep and not self.backend.supports_lockstep:
            raise RuntimeError("this backend cannot run in lockstep (only simulators can)")
        max_steps = None if duration_s is None else round(duration_s / self.period_s)
        start = time.monotonic()
        deadline = start
        k = 0
        while (max_steps is None or k < max_steps) and not should_stop():
            cycle = self.step()
            if on_cycle is not None:
                on_cycle(cycle)
            k += 1
            if not lockstep:
                deadline += self.period_s
                now = time.monotonic()
                if now > deadline:
                    self.stats.overruns += 1
                    missed = int((now - deadline) / self.period_s) + 1
                    deadline += missed * self.period_s
                time.sleep(max(0.0, deadline - time.monotonic()))
        self.stats.wall_s = time.monotonic() - start
        return self.stats
