"""``myod calibrate``: find each muscle's zero and usable range, the way a careful technician would.

Two phases; every set point goes through the
loop and tension watchdog of ``myod run`` (``ControlLoop.source``), so a tendon is never paid out below
the tension floor nor shortened above over-tension, and Ctrl-C ramps to hold.

1. **Zero**, with the arm on its stand (held in its neutral posture): take up the tendon slowly until its
   spring shows the pretension; that rest length is the zero, l = 0. On the stand the pose cannot move,
   so each zero is independent of the order and of the others' (still wrong) zeros.
2. **Range**, with the arm off the stand and every tendon at its zero, by one of two rules:

   - *alone* (soft springs): one muscle at a time, the others holding, pay the tendon out until its
     tension falls to the watchdog's release level (where it would stop paying out), and shorten it until
     the tension reaches just below over-tension, each bounded by the maximum travel;
   - *guided* (stiff springs, such as the MyoMuscle's: moved alone, a millimetre of tendon changes the
     tension by several newtons before the arm moves, so no muscle alone shows the arm's travel): every
     tendon follows at pretension while a hand moves the arm slowly through the range it will work in;
     each motor's excursion either side of its zero is that muscle's reach, the change of its path
     over the poses visited.

   l = +-1 lies symmetric about the zero (l = 0 is the safe posture), so the half range is the smaller
   reach (at least ``Limits.min_half_range_m``).

The spring's full scale (``spring_max_m``) is the sensor's, from its data sheet: without a known force it
cannot be measured, so it is kept as configured.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from myod.calibration import Calibration
from myod.config import Config, MuscleCalibration, spring_max_of
from myod.control.loop import ControlLoop

Step = Callable[[float], bool]  # run the loop this long in the present phase; False if the run was stopped
Wait = Callable[[Step], "str | None"]  # steps until the operator (or a timer) says go on; or why it cannot

SPEED_M_S = 0.005  # the fastest a set point moves while seeking
GAIN_PER_S = 3.0  # seek: metres/s of set-point speed per metre of spring elongation error
SETTLED_S = 0.6  # a seek has ended when set point and spring have been steady this long
SEEK_TIMEOUT_S = 20.0
REST_S = 10.0  # off the stand, the arm comes to rest before the sweeps
PROVISIONAL_REACH = 0.5
FOLLOW_GAIN_PER_S = 20.0  # guided: metres/s of set-point speed per metre of spring error (a stiff spring's
# few tenths of a millimetre of compression at the hand's speed); stable at 100 Hz and above
FOLLOW_SPEED_M_S = 0.05


@dataclass(frozen=True)
class Limits:
    """Where the sweeps stop, in the normalised spring reading s, and the maximum travel."""

    low_s: float  # paying out stops here: the watchdog's release level
    high_s: float  # shortening stops here: 10 % of pretension below over-tension
    travel_m: float
    min_half_range_m: float

    @classmethod
    def from_config(cls, config: Config, travel_m: float) -> "Limits":
        """The low limit is the watchdog's release level; the least half range is half the travel: a
        muscle that hangs almost slack at rest (the arm's weight on the others) still needs room for DEP
        and for the reflex, which shortens at most ``reflex_reach`` half ranges beyond l = -1."""
        alpha, safety = config.sensors.alpha, config.safety
        return cls(low_s=alpha * (min(1.0, 2 * safety.slack_tension_fraction) - 1.0),
                   high_s=safety.over_tension_level - 0.1 * alpha, travel_m=travel_m, min_half_range_m=0.5 * travel_m)


def provisional(config: Config, travel_m: float) -> Config:
    """The config with wide length ranges, centred where the config has them (or at the encoder zero):
    wide enough to reach a zero up to ``travel_m`` away and sweep ``travel_m`` beyond it. The reflex's
    reach below them is at most half such a range (``travel_m``, room enough), so that a long travel still
    fits the protocol's set points."""
    muscles = []
    for muscle in config.muscles:
        c = muscle.calibration
        centre = 0.0 if c is None else 0.5 * (c.length_min_m + c.length_max_m)
        wide = MuscleCalibration(length_min_m=centre - 2 * travel_m, length_max_m=centre + 2 * travel_m,
                                 spring_max_m=spring_max_of(config, muscle))
        muscles.append(muscle.model_copy(update={"calibration": wide}))
    safety = config.safety.model_copy(update={"reflex_reach": min(config.safety.reflex_reach, PROVISIONAL_REACH)})
    return config.model_copy(update={"muscles": muscles, "safety": safety})


def motor_position_m(cal: Calibration, i, l: np.ndarray):  # noqa: ANN001 - an index or an index array
    """Where muscle(s) ``i``'s motor is, in metres from the encoder zero, from the normalised length l."""
    return cal.centre_m[i] + l[i] * cal.half_range_m[i]


class Seek:
    """Set points for the connected muscles: the others at ``setpoint_m``, muscle ``k`` moving (at most
    SPEED_M_S, never beyond ``travel_m`` from where it starts) until its spring shows ``target_s``; with
    ``target_s`` None straight to ``goal_m``. Which way to seek is chosen at the first sample."""

    def __init__(self, cal: Calibration, idx: np.ndarray, setpoint_m: np.ndarray, k: int, *,
                 target_s: float | None = None, travel_m: float = 0.0, goal_m: float | None = None,
                 period_s: float) -> None:
        self.cal, self.idx, self.k, self.target_s = cal, idx, k, target_s
        self.setpoint_m = setpoint_m.copy()
        self.start_m = float(setpoint_m[k])
        self.travel_m, self.goal_m = travel_m, goal_m
        self.bound_m: float | None = goal_m
        self.step_m = SPEED_M_S * period_s
        self.history: list[tuple[float, float, float, float]] = []  # (time, set point m, motor position m, s)
        self.at_bound = False

    def __call__(self, x: np.ndarray, measurement) -> np.ndarray:  # noqa: ANN001
        i = self.idx[self.k]
        s = float(measurement.s[i])
        here = self.setpoint_m[self.k]
        if self.target_s is None:
            step = float(np.clip(self.goal_m - here, -self.step_m, self.step_m))
        else:
            error_m = (s - self.target_s) * self.cal.spring_max_m[i]  # too tight: pay out
            if self.bound_m is None:
                self.bound_m = self.start_m + np.copysign(self.travel_m, error_m)
            step = float(np.clip(GAIN_PER_S * error_m * self.step_m / SPEED_M_S, -self.step_m, self.step_m))
            self.at_bound = abs(here - self.bound_m) < 1e-9 and abs(error_m) > 0.0005
        low, high = sorted((self.start_m, self.bound_m))
        self.setpoint_m[self.k] = float(np.clip(here + step, low, high))
        position = float(motor_position_m(self.cal, i, measurement.l))
        self.history.append((measurement.time, self.setpoint_m[self.k], position, s))
        return (self.setpoint_m - self.cal.centre_m[self.idx]) / self.cal.half_range_m[self.idx]

    def _recent(self, seconds: float) -> list[tuple[float, float, float, float]]:
        end = self.history[-1][0]
        return [h for h in self.history if h[0] >= end - seconds]

    def settled(self, seconds: float = SETTLED_S) -> bool:
        """Steady for ``seconds``: the set point moved less than 0.1 mm (the seek has converged; the motor
        itself may dither about it), and s sits at its target (or the set point at its bound; or, going to
        a goal, the set point there)."""
        if not self.history or self.history[-1][0] - self.history[0][0] < seconds:
            return False
        recent = self._recent(seconds)
        if float(np.ptp([h[1] for h in recent])) >= 1e-4:
            return False
        if self.target_s is None:
            return abs(self.setpoint_m[self.k] - self.goal_m) < 1e-9
        tolerance = 0.0003 / self.cal.spring_max_m[self.idx[self.k]]
        return self.at_bound or abs(float(np.mean([h[3] for h in recent])) - self.target_s) < tolerance

    @property
    def result_m(self) -> float:
        """Where the motor settled: its measured position, the mean over the last SETTLED_S."""
        return float(np.mean([h[2] for h in self._recent(SETTLED_S)]))


class Follow:
    """Guided ranges: every connected tendon follows at pretension (its set point moves until its spring
    shows s = 0) while a hand moves the arm; each muscle's motor position is tracked, its extremes kept.
    ``homing`` then takes every set point back to its zero at SPEED_M_S. Following is not bounded by the
    travel (a tendon that stopped following would go slack or pull the arm): the (provisional) calibration
    bounds it, and the watchdog stops the run where the hand took the arm farther."""

    def __init__(self, cal: Calibration, idx: np.ndarray, setpoint_m: np.ndarray, zero_m: np.ndarray, *,
                 period_s: float) -> None:
        self.cal, self.idx, self.zero_m = cal, idx, zero_m
        self.setpoint_m = setpoint_m.copy()
        half = cal.half_range_m[idx]  # where the calibration clips set points: no wind-up beyond
        self.low_m, self.high_m = cal.centre_m[idx] - (1.0 + cal.reach) * half, cal.centre_m[idx] + half
        self.gain = FOLLOW_GAIN_PER_S * period_s
        self.step_m, self.home_step_m = FOLLOW_SPEED_M_S * period_s, SPEED_M_S * period_s
        self.least_m = np.full(len(idx), np.inf)  # the extremes of each motor's measured position
        self.most_m = np.full(len(idx), -np.inf)
        self.homing = False

    def __call__(self, x: np.ndarray, measurement) -> np.ndarray:  # noqa: ANN001
        c, i = self.cal, self.idx
        position = motor_position_m(c, i, measurement.l)
        if self.homing:
            step = np.clip(self.zero_m - self.setpoint_m, -self.home_step_m, self.home_step_m)
        else:
            np.minimum(self.least_m, position, out=self.least_m)
            np.maximum(self.most_m, position, out=self.most_m)
            error_m = measurement.s[i] * c.spring_max_m[i]  # too tight: pay out
            step = np.clip(self.gain * error_m, -self.step_m, self.step_m)
        self.setpoint_m = np.clip(self.setpoint_m + step, self.low_m, self.high_m)
        return (self.setpoint_m - c.centre_m[i]) / c.half_range_m[i]

    @property
    def home(self) -> bool:
        return bool(np.all(np.abs(self.setpoint_m - self.zero_m) < 1e-9))


@dataclass
class MuscleResult:
    name: str
    zero_m: float = float("nan")
    reach_out_m: float = float("nan")  # paid out from the zero until the release level (or the travel)
    reach_in_m: float = float("nan")  # shortened from the zero until below over-tension (or the travel)
    notes: list[str] = field(default_factory=list)

    @property
    def measured(self) -> bool:
        return bool(np.isfinite([self.zero_m, self.reach_out_m, self.reach_in_m]).all())

    def half_range_m(self, limits: Limits) -> float:
        return max(min(self.reach_out_m, self.reach_in_m, limits.travel_m), limits.min_half_range_m)


class Calibrator:
    """Runs the two phases on a loop brought up with the ``provisional`` config."""

    def __init__(self, loop: ControlLoop, limits: Limits, muscles: list[str], *, lockstep: bool,
                 should_stop=lambda: False, report=print) -> None:  # noqa: ANN001
        self.loop, self.limits, self.lockstep = loop, limits, lockstep
        self.should_stop, self.report = should_stop, report
        self.cal: Calibration = loop.backend.calibration
        self.idx = loop._connected_idx
        self.names = [loop.config.muscle_names[i] for i in self.idx]
        self.chosen = [self.names.index(n) for n in muscles]
        self.zero_m = self.cal.centre_m[self.idx].copy()  # the zeros as far as known: the others hold here
        self.setpoint_m = self.zero_m.copy()  # where each set point is now
        self.results = {self.names[k]: MuscleResult(self.names[k]) for k in self.chosen}

    @property
    def stopped(self) -> bool:
        return self.should_stop() or self.loop.supervisor.ramping_home or self.loop.link_lost is not None

    def run(self, wait_for_release: Wait, guided: Wait | None = None) -> str | None:
        """Both phases. ``wait_for_release`` returns when the arm is off its stand (or says why it cannot),
        holding every tendon at its zero meanwhile; ``guided``, if given, while a hand moves the arm through
        its range (the tendons following). None when every chosen muscle was measured, else why not."""
        self.report("phase 1, the arm on its stand: each tendon taken up to pretension (its zero)")
        self.zeros()
        if not self.stopped:
            problem = wait_for_release(self.hold)
            if problem:
                return problem
            self.report(f"phase 2, the arm free: at rest for {REST_S:g} s, then " + (
                "each tendon paid out to the release level and shortened to the tension limit (its range)"
                if guided is None else "every tendon following at pretension while the arm is moved through "
                "its working range (each motor's excursion is its range)"))
            if self.hold(REST_S):
                problem = self.ranges() if guided is None else self.guided_ranges(guided)
                if problem:
                    return problem
        if self.loop.link_lost is not None:
            return self.loop.link_lost
        if self.loop.supervisor.ramping_home:
            return f"{self.loop.supervisor.state.value}: {self.loop.supervisor.reason}"
        if self.should_stop():
            return "stopped by the operator"
        missing = [name for name, result in self.results.items() if not result.measured]
        return f"not measured: {', '.join(missing)}" if missing else None

    def zeros(self) -> None:
        """Phase 1 (the arm on its stand): each chosen tendon to pretension, the others holding."""
        for k in self.chosen:
            seek = self._seek(k, target_s=0.0, travel_m=self.limits.travel_m)
            if seek is None:
                return
            result = self.results[self.names[k]]
            if seek.at_bound:
                result.notes.append(f"no pretension within {1000 * self.limits.travel_m:g} mm of travel")
                continue
            self.zero_m[k] = result.zero_m = seek.result_m
            self.report(f"{self.names[k]:>20}: zero at {1000 * result.zero_m:+8.2f} mm")
            if self._seek(k, goal_m=result.zero_m, settle_s=0.2) is None:
                return

    def ranges(self) -> None:
        """Phase 2 (the arm free, every tendon at its zero): each chosen tendon paid out to the release
        level and shortened to just below over-tension, back to its zero after each."""
        for k in self.chosen:
            result = self.results[self.names[k]]
            if not np.isfinite(result.zero_m):
                continue
            zero, travel = result.zero_m, self.limits.travel_m
            out = self._seek(k, target_s=self.limits.low_s, travel_m=travel)
            if out is None or self._seek(k, goal_m=zero, settle_s=0.5) is None:
                return
            inward = self._seek(k, target_s=self.limits.high_s, travel_m=travel)
            if inward is None or self._seek(k, goal_m=zero, settle_s=0.5) is None:
                return
            result.reach_out_m = max(0.0, out.result_m - zero)
            result.reach_in_m = max(0.0, zero - inward.result_m)
            self._note_floor(result)
            self._note_travel(result, out.at_bound, inward.at_bound)
            self.report(f"{self.names[k]:>20}: pays out {1000 * result.reach_out_m:6.2f} mm to the release level"
                        f"{' (travel)' if out.at_bound else ''}, shortens {1000 * result.reach_in_m:6.2f} mm "
                        f"{'(travel)' if inward.at_bound else 'to the tension limit'}")
        floored = [r for r in self.results.values() if r.measured and self._floored(r)]
        if len(floored) == len(self.results) > 1:
            self.report("every half range was raised to the least: moved alone, a tendon this stiff reaches its "
                        "tension limit before the arm moves; calibrate with --ranges guided (docs/hardware.md)")

    def guided_ranges(self, guided: Wait) -> str | None:
        """Phase 2, guided: every connected tendon follows at pretension while ``guided`` lets a hand move
        the arm through its working range; then every set point back to its zero. Each chosen muscle's
        reaches are how far its motor went either side of its zero (at most the travel)."""
        travel = self.limits.travel_m
        follow = Follow(self.cal, self.idx, self.setpoint_m, self.zero_m, period_s=self.loop.period_s)
        problem = guided(lambda seconds: self._run(follow, lambda: False, seconds))
        if problem or self.stopped:
            return problem
        follow.homing = True
        if not self._run(follow, lambda: follow.home, SEEK_TIMEOUT_S):
            return None
        self.setpoint_m[:] = follow.setpoint_m
        for k in self.chosen:
            result = self.results[self.names[k]]
            if not np.isfinite(result.zero_m):
                continue
            result.reach_out_m = float(np.clip(follow.most_m[k] - result.zero_m, 0.0, travel))
            result.reach_in_m = float(np.clip(result.zero_m - follow.least_m[k], 0.0, travel))
            self._note_floor(result)
            self._note_travel(result, result.reach_out_m >= travel - 1e-9, result.reach_in_m >= travel - 1e-9)
            self.report(f"{self.names[k]:>20}: went {1000 * result.reach_out_m:6.2f} mm longer and "
                        f"{1000 * result.reach_in_m:6.2f} mm shorter than its zero")
        return None

    def _floored(self, result: MuscleResult) -> bool:
        return min(result.reach_out_m, result.reach_in_m) < self.limits.min_half_range_m

    def _note_travel(self, result: MuscleResult, out: bool, inward: bool) -> None:
        """The shorter reach, which sets the half range, ended at the travel limit, not at the tension it
        sought: the range may be wider. (A longer reach cut by the travel changes nothing.)"""
        limited = out if result.reach_out_m <= result.reach_in_m else inward
        ways = " and ".join(way for way, hit in (("paying out", out), ("shortening", inward)) if hit)
        if limited:
            result.notes.append(f"{ways} stopped at the travel limit ({1000 * self.limits.travel_m:g} mm), not at the "
                                "tension sought: its range may be wider (a longer --travel)")

    def _note_floor(self, result: MuscleResult) -> None:
        if self._floored(result):
            result.notes.append(f"half range raised to the least, {1000 * self.limits.min_half_range_m:g} mm")

    def hold(self, seconds: float) -> bool:
        """Every tendon at its zero for ``seconds`` (the arm settles); False if the run was stopped."""
        if not self.chosen:
            return True
        seek = Seek(self.cal, self.idx, self.zero_m, self.chosen[0], goal_m=float(self.zero_m[self.chosen[0]]),
                    period_s=self.loop.period_s)
        return self._run(seek, lambda: False, seconds)

    def _seek(self, k: int, *, target_s: float | None = None, travel_m: float = 0.0, goal_m: float | None = None,
              settle_s: float = SETTLED_S) -> Seek | None:
        """One seek of muscle k, the others at their zeros; the Seek, or None if the run was stopped."""
        self.setpoint_m[:] = np.where(np.arange(len(self.idx)) == k, self.setpoint_m, self.zero_m)
        seek = Seek(self.cal, self.idx, self.setpoint_m, k, target_s=target_s, travel_m=travel_m, goal_m=goal_m,
                    period_s=self.loop.period_s)
        if not self._run(seek, lambda: seek.settled(settle_s), SEEK_TIMEOUT_S):
            return None
        if not seek.settled(settle_s):
            self.results[self.names[k]].notes.append(f"a seek did not settle within {SEEK_TIMEOUT_S:g} s")
        self.setpoint_m[:] = seek.setpoint_m
        return seek

    def _run(self, source, done, limit_s: float) -> bool:  # noqa: ANN001
        self.loop.source = source
        start = self.loop.stats.robot_time_s
        self.loop.run(lockstep=self.lockstep, should_stop=lambda: self.stopped or done()
                      or self.loop.stats.robot_time_s - start >= limit_s)
        return not self.stopped

    def measurements_mm(self) -> dict[str, dict[str, float | None]]:
        """What was measured, in mm by muscle (None: not measured), as the summary prints it."""
        def mm(value: float) -> float | None:
            return round(1000 * value, 3) if np.isfinite(value) else None
        return {what: {name: mm(getattr(result, attribute)) for name, result in self.results.items()}
                for what, attribute in (("zero_mm", "zero_m"), ("pays_out_mm", "reach_out_m"),
                                        ("shortens_mm", "reach_in_m"))}

    def calibration_of(self, config: Config) -> dict[str, dict[str, float]]:
        """The new calibration of every measured muscle, as the config reads it."""
        found = {}
        for muscle in config.muscles:
            result = self.results.get(muscle.name)
            if result is None or not result.measured:
                continue
            half = result.half_range_m(self.limits)
            found[muscle.name] = {"length_min_m": round(result.zero_m - half, 6),
                                  "length_max_m": round(result.zero_m + half, 6),
                                  "spring_max_m": spring_max_of(config, muscle)}
        return found
