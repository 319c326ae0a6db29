"""What the operator sees while myod runs and after: live figures and the end-of-run summary.

``StatusTracker`` observes cycles (cheaply: heavy work only a few times a second); renderers turn its
snapshot into a rich table for a terminal or a single log line for journald and pipes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from rich.table import Table

from myod.backend import Backend
from myod.control.loop import ControlLoop
from myod.control.observer import Cycle, Observer
from myod.interfaces.messages import MessageBuilder


@dataclass(frozen=True)
class StatusFigures:
    robot_time_s: float
    rate_hz: float
    steps: int
    overruns: int
    invalid_cycles: int
    kappa: float
    tau: float
    mean_abs_y: float
    spring_min: float
    spring_max: float
    slack_fraction: float
    state: str
    reason: str
    reflexes: int
    dislocations: int | None
    kappa_c: float | None = None  # where the arm starts moving by itself, when known (docs/explore.md)


class StatusTracker(Observer):
    """Observes the loop; keeps a rate estimate, recent |y| and spring range, and (sim) tip motion."""

    def __init__(self, loop: ControlLoop, backend: Backend, builder: MessageBuilder | None = None,
                 ground_truth_every: int = 10) -> None:
        """``builder``: the run's (its ground truth is read once per cycle for everyone)."""
        self.loop = loop
        self.backend = backend
        self.builder = builder or MessageBuilder(loop)
        self._every = ground_truth_every
        self._window_start = time.monotonic()
        self._window_steps = 0
        self._rate = 0.0
        self._y_abs = 0.0
        self._s = np.zeros(len(loop.connected))
        self._tips: list[list[float]] = []
        self.dislocations: int | None = None

    def on_cycle(self, cycle: Cycle) -> None:
        self._window_steps += 1
        if cycle.y is not None:
            self._y_abs = 0.98 * self._y_abs + 0.02 * float(np.abs(cycle.y).mean())
        self._s = cycle.measurement.s
        if cycle.index % self._every == 0:
            truth = self.builder.truth(cycle)
            if truth is not None:
                self._tips.append(truth["tip_position_m"])
                self.dislocations = truth["dislocations"]
        now = time.monotonic()
        if now - self._window_start >= 1.0:
            self._rate = self._window_steps / (now - self._window_start)
            self._window_start, self._window_steps = now, 0

    def snapshot(self) -> StatusFigures:
        stats, dep = self.loop.stats, self.loop.controller
        s = self._s[self.loop.connected]
        return StatusFigures(
            robot_time_s=stats.robot_time_s, rate_hz=self._rate, steps=stats.steps, overruns=stats.overruns,
            invalid_cycles=stats.invalid_cycles, kappa=dep.kappa, tau=dep.tau, mean_abs_y=self._y_abs,
            spring_min=float(s.min()), spring_max=float(s.max()), slack_fraction=stats.slack_fraction,
            state=self.loop.supervisor.state.value, reason=self.loop.supervisor.reason,
            reflexes=self.loop.watchdog.reflex_count, dislocations=self.dislocations, kappa_c=self.loop.kappa_c)

    @property
    def tip_std_m(self) -> float | None:
        """Standard deviation of the tip position over the run (norm over x, y, z); sim only."""
        if len(self._tips) < 2:
            return None
        return float(np.linalg.norm(np.std(np.array(self._tips), axis=0)))


def status_table(snap: StatusFigures, robot: str, backend: str) -> Table:
    table = Table(title=f"myod: {robot} ({backend})", title_justify="left", show_header=False, box=None)
    table.add_column(style="bold cyan")
    table.add_column()
    colour = {"RUNNING": "green", "PAUSED": "yellow"}.get(snap.state, "bold red")
    table.add_row("state", f"[{colour}]{snap.state}[/{colour}]  {snap.reason}")
    table.add_row("time", f"{snap.robot_time_s:9.2f} s   {snap.steps} steps")
    table.add_row("rate", f"{snap.rate_hz:7.1f} Hz   overruns {snap.overruns}   invalid {snap.invalid_cycles}")
    against = f"   ({snap.kappa / snap.kappa_c:.2g}x kappa_c {snap.kappa_c:.2g})" if snap.kappa_c else ""
    table.add_row("kappa / tau", f"{snap.kappa:.3g} / {snap.tau:.3g}{against}")
    table.add_row("mean |y|", f"{snap.mean_abs_y:.3f}")
    table.add_row("spring s", f"{snap.spring_min:+.3f} .. {snap.spring_max:+.3f}   slack {100 * snap.slack_fraction:.1f} %")
    dislocations = "" if snap.dislocations is None else f"   dislocations {snap.dislocations}"
    table.add_row("safety", f"reflexes {snap.reflexes}{dislocations}")
    table.add_row("", "[dim]Ctrl-C stops[/dim]")
    return table


def status_line(snap: StatusFigures) -> str:
    dislocations = "" if snap.dislocations is None else f" dislocations={snap.dislocations}"
    return (f"state={snap.state} t={snap.robot_time_s:.2f}s rate={snap.rate_hz:.1f}Hz overruns={snap.overruns} "
            f"invalid={snap.invalid_cycles} kappa={snap.kappa:.3g} tau={snap.tau:.3g} "
            f"mean_abs_y={snap.mean_abs_y:.3f} spring={snap.spring_min:+.3f}..{snap.spring_max:+.3f} "
            f"slack={100 * snap.slack_fraction:.1f}% reflexes={snap.reflexes}{dislocations}")


def plain(value: object) -> object:
    """numpy scalars and arrays as Python numbers and lists, recursively: what the summary prints."""
    if isinstance(value, dict):
        return {plain(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    return value


def summary(loop: ControlLoop, tracker: StatusTracker) -> dict[str, object]:
    """End-of-run figures (printed by ``myod run``; also handy in tests)."""
    stats, truth = loop.stats, loop.backend.ground_truth()
    final = loop.watchdog.last[loop.connected]
    return plain({
        "state": f"{loop.supervisor.state.value} ({loop.supervisor.reason})",
        "steps": stats.steps,
        "control_time_s": round(stats.steps * loop.period_s, 6),
        "wall_time_s": round(stats.wall_s, 3),
        "real_time_factor": round((stats.steps * loop.period_s) / stats.wall_s, 1) if stats.wall_s else None,
        "overruns": stats.overruns,
        "invalid_cycles": stats.invalid_cycles,
        # The loop's own timing, ms [p50, p99, max]: start lateness (real time), compute, observers' share.
        "cycle_timing_ms": stats.timing.summary_ms(),
        "telemetry_dropped": stats.telemetry_dropped,
        "motion_amplitude_x": round(stats.motion_amplitude, 4),
        "tip_motion_std_m": None if tracker.tip_std_m is None else round(tracker.tip_std_m, 4),
        "slack_fraction": round(stats.slack_fraction, 4),
        "watchdog_slack_time_s": round(loop.watchdog.slack_cycles * loop.period_s, 2),
        "reflexes": loop.watchdog.reflex_count,
        "dislocations": None if truth is None else truth["dislocations"],
        "events": dict(loop.events.counts),
        # Where the set points ended: 0 is the safe posture, every tendon at pretension.
        "final_setpoint_max_abs": round(float(np.abs(final).max()), 4),
        "final_setpoints": [round(float(v), 3) for v in final],
    })
