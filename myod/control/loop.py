"""The control loop: read -> DEP -> watchdog -> write, at a fixed rate or in lockstep.

Real time: cycles start on absolute monotonic deadlines t0 + k*period, so timing errors never
accumulate; a cycle that ends after the next deadline counts as an overrun and the missed deadlines
are skipped (no catch-up bursts). Lockstep: the backend advances exactly one period per cycle, as
fast as the CPU allows; with the same seed a run reproduces bit for bit.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from myod.backend import Backend, Command, Measurement
from myod.config import Config
from myod.control import params
from myod.control.dep import DEP
from myod.control.jog import JOG_SPEED_PER_S, jog_request
from myod.control.nudge import Nudge, NudgeError, parse_request
from myod.control.observer import Cycle, Observer, WatchdogFlags, stop_all
from myod.control.requests import RequestQueue
from myod.events import Event, EventLog
from myod.safety.supervisor import ACTIONS, CommandRejected, State, Supervisor
from myod.safety.trips import LoopTrips, ramp_home
from myod.safety.watchdog import Watchdog


LEAVES_ESTOP = ("clear_fault", "resume")  # the actions an E-stop refuses when they came before it took effect
STALL_WARNING_S = 0.05  # a cycle this late is logged: boards and guards time out at about twice this

log = logging.getLogger(__name__)


def _short(value: object, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def make_controller(config: Config) -> DEP:
    n = sum(m.connected for m in config.muscles)
    d = config.dep
    return DEP(n, n, kappa=d.kappa, tau=d.tau, theta=d.theta, r=d.r, lam=d.lam, bias=d.bias,
               period=d.periodicity.period_steps if d.periodicity.enabled else None,
               soft_start=round(d.soft_start_s * config.rate_hz))


class CycleTiming:
    """The loop's own timing over the last ``WINDOW`` cycles, in seconds: how late each cycle started
    (real time; 0 in lockstep), its compute (read to write and advance) and what its observers took on
    the loop's thread."""

    WINDOW = 1 << 15  # 164 s at 200 Hz
    KINDS = ("late", "compute", "observers")

    def __init__(self) -> None:
        self._values = np.zeros((len(self.KINDS), self.WINDOW))
        self.cycles = 0

    def add(self, late: float, compute: float, observers: float) -> None:
        i = self.cycles % self.WINDOW
        values = self._values
        values[0, i], values[1, i], values[2, i] = late, compute, observers
        self.cycles += 1

    def summary_ms(self) -> dict[str, list[float]]:
        """{"late": [p50, p99, max], "compute": ..., "observers": ...} in ms; empty before a cycle."""
        if not self.cycles:
            return {}
        values = self._values[:, : min(self.cycles, self.WINDOW)] * 1e3
        p50, p99 = np.percentile(values, [50, 99], axis=1)
        peak = values.max(axis=1)
        return {kind: [round(float(p50[k]), 3), round(float(p99[k]), 3), round(float(peak[k]), 3)]
                for k, kind in enumerate(self.KINDS)}


@dataclass
class LoopStats:
    """Running figures for the live status and the end-of-run summary (cheap to update)."""

    steps: int = 0
    controlled_steps: int = 0  # cycles in which the controller drove the robot (RUNNING)
    overruns: int = 0
    invalid_cycles: int = 0
    slack_cycles: int = 0
    wall_s: float = 0.0
    robot_time_s: float = 0.0
    telemetry_dropped: int = 0  # cycles the telemetry thread could not take (myod.interfaces.telemetry)
    timing: CycleTiming = field(default_factory=CycleTiming, repr=False)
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


class ControlLoop:
    """read -> (RUNNING: DEP) -> watchdog -> write, with the supervisor deciding what the set points aim at."""

    def __init__(self, config: Config, backend: Backend, controller: DEP | None = None, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        """``clock`` and ``sleep``: the wall clock a real-time run keeps (tests: a virtual one)."""
        self.config = config
        self.clock, self.sleep = clock, sleep
        self.backend = backend
        self.controller = controller or make_controller(config)
        self.connected = np.array([m.connected for m in config.muscles])
        self._connected_idx = np.flatnonzero(self.connected)
        self._connected_names = [config.muscle_names[i] for i in self._connected_idx]
        self.events = EventLog()
        self.watchdog = Watchdog(config, self.events)
        self.supervisor = Supervisor(self.events, trips_enabled=config.safety.enabled)
        self.period_s = config.period_s
        self.stats = LoopStats()
        self._slack_level = -config.sensors.alpha
        self._hold_step = self.period_s / config.safety.hold_ramp_s
        self.trips = LoopTrips(config, self.supervisor, self.events, self._connected_idx)
        self.requests = RequestQueue()
        self.link_lost: str | None = None  # why the robot can no longer be reached; the run ends
        # An operator tool's set points (connected muscles) in place of the controller's, e.g. myod jog:
        # called while RUNNING, filtered by the watchdog like the controller's output.
        self.source: Callable[[np.ndarray, Measurement], np.ndarray] | None = None
        self.first_index = 0  # a resumed run counts its cycles on from the snapshot's
        # While PAUSED, set points an operator jogs towards ({muscle index: l}); cleared on leaving PAUSED.
        self._jog_goals: dict[int, float] = {}
        self._jog_step = JOG_SPEED_PER_S * self.period_s
        # A meta-controller's signal superimposed on y while RUNNING (myod.control.nudge), and its bounds.
        self.nudge = Nudge(len(self._connected_idx), self.period_s)
        self.nudge_max, self.nudge_rate = config.nudge.max, config.nudge.rate_per_s
        self.kappa_c = config.dep.kappa_c  # where self-excitation starts, when measured (for display)
        self.observers: list[Observer] = []
        self._last_cycle_start: float | None = None  # monotonic, real-time runs: the freeze check
        self._begun = False  # backend.begin() called (the first run)

    # -- observers (``myod.control.observer``) -------------------------------------------------------------
    def add_observer(self, observer: Observer) -> None:
        """``observer.on_cycle`` after every cycle of ``run``, ``on_event`` for every event."""
        self.observers.append(observer)
        self.events.listeners.append(observer.on_event)

    def stop_observers(self) -> None:
        """Each observer's ``stop``, once, even when another's fails (a recording is closed even if the
        Zenoh session will not close); they hear nothing more. The first failure is raised afterwards."""
        observers, self.observers = self.observers, []
        for observer in observers:
            self.events.listeners.remove(observer.on_event)
        stop_all(observers)

    # -- operator commands -------------------------------------------------------------------------
    def submit(self, action: str) -> Future:
        """From any thread: carried out at the start of a coming cycle (estop: the next one, first); the
        future holds the reply (a message) or raises CommandRejected, or Busy (too many waiting)."""
        if action not in ACTIONS:  # refused at once, never queued
            future: Future = Future()
            future.set_exception(CommandRejected(f"unknown action {_short(action)}; one of {', '.join(ACTIONS)}"))
            return future
        return self.requests.submit(action)

    def submit_params(self, changes: object) -> Future:
        """From any thread: validated now (ParamError, nothing queued), applied together at the start of
        a coming cycle; the future holds the new parameter set."""
        return self.requests.submit("params", params.validate(changes))

    def submit_jog(self, muscle: object, to: object) -> Future:
        """From any thread: while PAUSED, move one muscle's set point towards ``to`` (l) at
        JOG_SPEED_PER_S, through the watchdog; checked now (CommandRejected, nothing queued)."""
        try:
            name, goal = jog_request(muscle, to, self._connected_names)
        except ValueError as exc:
            future: Future = Future()
            future.set_exception(CommandRejected(str(exc)))
            return future
        return self.requests.submit("jog", {name: goal})

    def submit_nudge(self, request: object) -> Future:
        """From any thread: a signal to superimpose on y (``myod.control.nudge``), checked now (CommandRejected,
        nothing queued), taken at the start of a coming cycle while RUNNING; the future holds the reply."""
        try:
            parsed = parse_request(request, self._connected_names)
        except NudgeError as exc:
            future: Future = Future()
            future.set_exception(CommandRejected(f"nudge: {exc}"))
            return future
        return self.requests.submit("nudge", {"request": parsed})

    def params(self) -> dict[str, float]:
        dep = self.controller
        return {"kappa": dep.kappa, "tau": dep.tau, "bias": float(dep.bias[0]), "r": dep.r,
                "nudge_max": self.nudge_max, "nudge_rate": self.nudge_rate}

    def apply_params(self, changes: dict[str, float]) -> dict[str, float]:
        """Apply validated values atomically (all or none) between two cycles; returns the new set."""
        checked = params.validate(changes)
        dep = self.controller
        if "kappa" in checked:
            dep.kappa = checked["kappa"]
        if "tau" in checked:
            dep.tau = checked["tau"]
        if "bias" in checked:
            dep.set_bias(checked["bias"])
        if "r" in checked:
            dep.r = checked["r"]
        self.nudge_max = checked.get("nudge_max", self.nudge_max)
        self.nudge_rate = checked.get("nudge_rate", self.nudge_rate)
        text = ", ".join(f"{k} = {v:g}" for k, v in checked.items())
        self.events.add(Event(self.stats.robot_time_s, "params", f"parameters changed: {text}"))
        return self.params()

    def command(self, action: str) -> str:
        """From the loop's own thread (or while it is not running): carried out now."""
        return self._carry_out(action)

    def _carry_out(self, action: str) -> str:
        now = self.stats.robot_time_s
        reply = self.supervisor.command(action, now)  # raises CommandRejected, changing nothing
        if action == "estop":
            self.backend.estop()
        elif action == "clear_fault":
            self.backend.clear_faults()
            self.trips.cleared(self.stats.steps, self.backend.clear_grace_cycles)
        elif action == "reset":
            self.controller.reset()
            self.events.add(Event(now, "reset", "controller reset: C = 0"))
            reply = "controller reset: C = 0"
        return reply

    def _serve_requests(self) -> None:
        """What other threads asked for, bounded per cycle (``myod.control.requests``); estop first, and
        final: whatever was asked before it took effect and would leave ESTOP (clear_fault, resume, from
        this cycle or still waiting) is refused; only what is sent after it counts."""
        estops, groups = self.requests.take()
        if estops:
            self._answer(estops, lambda: self._carry_out("estop"))
            refusal = CommandRejected("refused: an E-stop came at the same time; send clear_fault again to leave "
                                      "ESTOP")
            self.requests.refuse_waiting(LEAVES_ESTOP, refusal)
            for group in [g for g in groups if g.action in LEAVES_ESTOP]:
                for future in group.futures:
                    future.set_exception(refusal)
            groups = [g for g in groups if g.action not in LEAVES_ESTOP]
        for group in groups:
            if group.action == "params":
                self._answer(group.futures, lambda: self.apply_params(group.params))
            elif group.action == "jog":
                self._answer(group.futures, lambda: self._jog(group.params))
            elif group.action == "nudge":
                self._answer(group.futures, lambda: self._nudge(group.params["request"]))
            else:
                self._answer(group.futures, lambda: self._carry_out(group.action))

    def _nudge(self, request) -> str:  # noqa: ANN001 - a NudgeRequest
        state, now = self.supervisor.state, self.stats.robot_time_s
        if self.supervisor.stopping or state is not State.RUNNING or self.source is not None:
            raise CommandRejected(f"nudge: only while RUNNING with the controller driving (state {state.value}"
                                  f"{', shutting down' if self.supervisor.stopping else ''})")
        if not self.nudge.active:
            self.events.add(Event(now, "nudge", f"a superimposed signal begins (lease {request.lease_s:g} s, at most "
                                                f"{self.nudge_max:g}, {self.nudge_rate:g}/s)"))
        self.nudge.set(request, now)
        clipped = [n for n, v in zip(self._connected_names, np.abs(request.rows).max(axis=0)) if v > self.nudge_max]
        return (f"superimposed for {request.lease_s:g} s" + (f" as a pattern of {len(request.rows)} rows" if
                request.dt_s else "") + (f"; clipped to +-{self.nudge_max:g}: {', '.join(clipped)}" if clipped else ""))

    def _with_nudge(self, y: np.ndarray | None, now: float) -> np.ndarray | None:
        """y plus the superimposed signal; not RUNNING with the controller driving (y None), it ends at once."""
        if not self.nudge.active:
            return y
        if y is None or self.source is not None:
            self.nudge.clear()
            self.events.add(Event(now, "nudge_end", "the superimposed signal ends: not running"))
            return y
        value = self.nudge.step(now, self.nudge_max, self.nudge_rate)
        if not self.nudge.active:
            self.events.add(Event(now, "nudge_end", "the superimposed signal has decayed to zero (its lease ran out)"))
        return y + value

    def _jog(self, goals: dict[str, float]) -> str:
        state = self.supervisor.state
        if self.supervisor.stopping or state is not State.PAUSED:
            raise CommandRejected(f"jog: only while PAUSED (state {state.value}"
                                  f"{', shutting down' if self.supervisor.stopping else ''}); hold first")
        names = self.config.muscle_names
        self._jog_goals.update({names.index(name): goal for name, goal in goals.items()})
        text = ", ".join(f"{name} to l = {goal:+.2f}" for name, goal in goals.items())
        self.events.add(Event(self.stats.robot_time_s, "jog", f"jog {text}"))
        return f"jogging {text}"

    @staticmethod
    def _answer(futures: list[Future], work: Callable[[], object]) -> None:
        try:
            result = work()
        except (CommandRejected, params.ParamError) as exc:
            for future in futures:
                future.set_exception(exc)
        else:
            for future in futures:
                future.set_result(result)

    # -- the cycle ---------------------------------------------------------------------------------
    def step(self) -> Cycle:
        """One control cycle: read -> controller -> safety -> write. Invalid or non-finite sensors: no
        learning, set points held."""
        if not self._begun:  # arm the boards now, with everything else built: nothing slow comes between
            self._begun = True
            self.backend.begin()
        self._serve_requests()
        measurement = self.backend.read()
        now = measurement.time
        self.supervisor.start(now)
        self.trips.backend(self.backend.faults(), now, self.stats.steps)
        y = self._control(measurement)
        self.stats.controlled_steps += y is not None
        command, trips = self.watchdog.filter(self._target(self._with_nudge(y, now)), measurement)
        for reason in trips:
            self.supervisor.trip(reason, now)
        self.backend.write(command)
        self.backend.advance(self.period_s)
        self._check_link(now)
        any_slack = bool((measurement.s[self._connected_idx] <= self._slack_level).any())
        self.stats.add(measurement.x, any_slack)
        self.stats.robot_time_s = now
        return self._record(measurement, y, command)

    def _control(self, measurement: Measurement) -> np.ndarray | None:
        """The controller's (or an operator source's) output while RUNNING on valid data, else None."""
        x = measurement.x[self._connected_idx]
        y = None
        valid = bool(measurement.valid[self._connected_idx].all())
        if valid and self.supervisor.controlling:
            try:
                y = self.controller.step(x) if self.source is None else self.source(x, measurement)
            except ValueError:
                valid = False
        if valid:
            self.trips.valid()
        else:
            self.stats.invalid_cycles += 1
            self.trips.invalid(measurement, measurement.time)
        return y

    def _check_link(self, now: float) -> None:
        lost = self.backend.link_lost()
        if lost is not None and self.link_lost is None:
            self.link_lost = lost
            self.supervisor.fail(lost, now, always=True)  # even with safety off: nothing can be controlled

    def _record(self, measurement: Measurement, y: np.ndarray | None, command: Command) -> Cycle:
        wd, sup, stats = self.watchdog, self.supervisor, self.stats
        flags = WatchdogFlags(wd.reflex.copy(), wd.release_blocked.copy(), wd.over_tension.copy())
        return Cycle(self.first_index + stats.steps - 1, measurement, y, command, sup.state.value, sup.reason,
                     sup.controlling, self.params(), flags, wd.reflex_count, stats.overruns, stats.invalid_cycles,
                     self.nudge.value.copy() if self.nudge.active else None)

    # -- snapshots: myod run --resume ----------------------------------------------------------------
    def snapshot(self, cycle: Cycle) -> dict:
        """After ``cycle``: the controller's history, the watchdog's state and (simulators) the robot's,
        from which ``restore`` continues the run."""
        return {"time": cycle.measurement.time, "cycle": cycle.index, "params": self.params(),
                "controller": self.controller.state(), "watchdog": self.watchdog.state(),
                "robot": self.backend.snapshot()}

    def restore(self, snapshot: dict, *, robot: bool = True) -> None:
        """Continue from a snapshot, before the first cycle. ``robot=False`` (or a backend that cannot):
        the controller only, as on the real robot, whose physical state no snapshot can set."""
        robot = robot and snapshot.get("robot") is not None and self.backend.supports_snapshot
        self.apply_params(snapshot["params"])
        self.controller.restore(snapshot["controller"])
        self.watchdog.restore(snapshot["watchdog"])
        if robot:
            self.backend.restore(snapshot["robot"])
        self.first_index = int(snapshot["cycle"]) + 1
        self.events.add(Event(snapshot["time"], "resume", f"resumed from the snapshot at t = {snapshot['time']:.2f} s "
                              f"({'controller and robot' if robot else 'controller only'})"))

    def _target(self, y: np.ndarray | None) -> np.ndarray:
        """What the set points should aim at this cycle, by state."""
        last = self.watchdog.last
        if self._jog_goals and self.supervisor.state is not State.PAUSED:
            self._jog_goals.clear()
        if y is not None:
            last[self._connected_idx] = y
        elif self.supervisor.ramping_home:
            ramp_home(last, self._hold_step)
        else:  # PAUSED: where it was, or towards what an operator jogged it to
            for i, goal in self._jog_goals.items():
                last[i] += min(max(goal - last[i], -self._jog_step), self._jog_step)
        return last

    def run(
        self,
        *,
        duration_s: float | None = None,
        lockstep: bool = False,
        should_stop: Callable[[], bool] = lambda: False,
        on_cycle: Callable[[Cycle], None] | None = None,
    ) -> LoopStats:
        """Run until ``duration_s`` of robot time has passed (None: forever), ``should_stop()``, or the
        robot link is lost (``link_lost`` says why)."""
        if lockstep and not self.backend.supports_lockstep:
            raise RuntimeError("this backend cannot run in lockstep (only simulators can)")

        max_steps = None if duration_s is None else round(duration_s / self.period_s)
        self._last_cycle_start = None  # a pause between two runs is the caller's, not a freeze
        start = self.clock()
        deadline = start
        k = 0
        clock, timing = self.clock, self.stats.timing
        while (max_steps is None or k < max_steps) and not should_stop() and self.link_lost is None:
            began = clock()
            if not lockstep:
                self._check_frozen(began)
            cycle = self.step()
            stepped = clock()
            for observer in self.observers:
                observer.on_cycle(cycle)
            if on_cycle is not None:
                on_cycle(cycle)
            now = clock()
            timing.add(0.0 if lockstep else max(0.0, began - deadline), stepped - began, now - stepped)
            k += 1
            if not lockstep:
                deadline += self.period_s
                if now > deadline:
                    self.stats.overruns += 1
                    self.trips.overrun(self.stats.robot_time_s, now)
                    if now - deadline > STALL_WARNING_S:
                        log.warning("cycle %d ended %.0f ms after its deadline: the loop stalled", self.stats.steps,
                                    1000 * (now - deadline))
                    missed = int((now - deadline) / self.period_s) + 1
                    deadline += missed * self.period_s
                self.backend.idle(deadline, self.clock, self.sleep)
        self.stats.wall_s += self.clock() - start
        return self.stats

    def _check_frozen(self, now: float) -> None:
        """Real time: a gap since the previous cycle far beyond the period means the loop did not run
        (SIGSTOP, a stalled VM, a debugger); meanwhile the boards held or myod guard stopped the motors.
        Driving on as if nothing happened would fight them: FAULT, every motor held, until clear_fault."""
        gap = now - self._last_cycle_start if self._last_cycle_start is not None else 0.0
        self._last_cycle_start = now
        if gap > self.config.safety.freeze_fault_s and self.supervisor.trips_enabled:
            reason = (f"the loop was frozen for {1000 * gap:.0f} ms (SIGSTOP, a stalled machine, a debugger): "
                      "nothing drives until clear_fault")
            log.error("%s", reason)
            self.supervisor.fail(reason, self.stats.robot_time_s)
            self.backend.estop()

    def shutdown(self, *, lockstep: bool = False, on_cycle: Callable[[Cycle], None] | None = None) -> None:
        """Stop the way a tendon robot must: ramp to the safe posture (tendons at pretension), then
        return; closing the backend then tells the boards to hold. From here on no operator command but
        estop is taken (the supervisor's shutdown latch), and requests still waiting are refused.

        ``hold_ramp_s`` takes every set point home from anywhere in [-1, 1] (beyond -1 only the reflex
        holds one, and it lets go where the tendon is taut). With the link lost there is nothing to ramp:
        the boards hold on their own."""
        self.supervisor.shutdown(self.stats.robot_time_s)
        if self.link_lost is None:
            self.run(duration_s=self.config.safety.hold_ramp_s + 0.2, lockstep=lockstep, on_cycle=on_cycle)
        self.requests.close("the daemon has stopped")
