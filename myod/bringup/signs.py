"""``myod check-wiring``, first part (the Myorobotics motor driver boards, motor-board profile): find each
motor's signs and its spring's zero on the robot, before anything closes a loop on them.

The boards' public API leaves open which way a positive duty turns the motor, which way its encoder
counts, and which way and from where the spring's incremental encoder counts (from wherever the board
powered up). The host's position loop, tension floor and watchdog all read through these, so they are
measured with the loops open: with the arm on its stand (its pose held, so a tendon let slack harms
nothing), each motor in turn gets a small duty one way, then the other, while every other motor gets
duty 0 (the gearbox holds it), and comes back to where it started after each push.

What a push shows, per motor:

- **encoder sign**: which way the encoder counted under a positive duty (+1: up);
- **direction** (does a positive duty lengthen the tendon): a spring only pushes back one way. Paying
  out, its reading changes until the tendon is slack and then stays put for the rest of the push;
  winding in, it keeps changing until the push stops at its spring limit. The push whose spring ended
  flat paid out;
- **spring sign**: which way the spring's count went while winding in (+1: up, as the host counts);
- **spring zero**: the count on the flat end of the paying-out push (the spring slack).

Bounds (this is open-loop, so the probe keeps them itself, besides the per-motor latches that do not
depend on the signs: stale, rejected or implausible readings, stall, over-current): at most
``duty`` of 4000, ``travel_m`` of encoder from the start, the spring's count changed by at most
``spring_limit_m`` (well below the over-tension level), ``push_s`` per push, one motor at a time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from myod.config import Config

FLAT_M = 0.002  # the last this much of a push's travel tells whether its spring went slack
SETTLE_S = 0.15  # duty 0 after each push and return: the motor stops, the spring settles


@dataclass
class ProbeLimits:
    duty: float  # |duty| of each push, of the boards' 4000
    travel_m: float  # encoder travel from the start at which a push ends
    spring_limit_m: float  # spring change at which a push ends (winding in)
    push_s: float  # the longest a push or a return may take
    flat_ticks: float  # a spring that changed by no more than this over FLAT_M of travel is slack
    changed_ticks: float  # the least change of a winding push's spring that counts as an answer

    @classmethod
    def for_muscle(cls, config: Config, spring_max_m: float, m_per_tick: float, duty: float = 600.0,
                   travel_m: float | None = None) -> "ProbeLimits":
        """From the config: the spring's pretension deflection (alpha of its full scale) must be paid out
        with room to spare, and winding in stops at half the room above it (below the over-tension level)."""
        alpha = config.sensors.alpha
        pretension_m = alpha * spring_max_m
        room = min(0.5 * (1.0 - alpha), 0.8 * config.safety.over_tension_level)
        travel = travel_m if travel_m is not None else min(0.05, 1.5 * pretension_m + 2 * FLAT_M)
        return cls(duty=duty, travel_m=travel, spring_limit_m=room * spring_max_m, push_s=3.0,
                   flat_ticks=max(5.0, 0.01 * spring_max_m / m_per_tick),
                   changed_ticks=max(20.0, 0.1 * pretension_m / m_per_tick))


@dataclass
class Push:
    """One open-loop push of one motor: the encoder and the spring along the way (boards' counts)."""

    duty_sign: int
    counts: list[float] = field(default_factory=list)
    ticks: list[float] = field(default_factory=list)
    ended: str = ""  # travel, spring, time, latched, stopped

    def moved(self) -> float:
        return self.counts[-1] - self.counts[0] if self.counts else 0.0

    def spring_change(self) -> float:
        return self.ticks[-1] - self.ticks[0] if self.ticks else 0.0

    def end_slope(self, m_per_count: float) -> tuple[float, np.ndarray]:
        """The spring's change over the push's last FLAT_M of travel, and its counts there."""
        travel = np.abs(np.array(self.counts) - self.counts[0]) * m_per_count
        tail = travel >= travel[-1] - FLAT_M
        ticks = np.array(self.ticks)[tail]
        return float(ticks.max() - ticks.min()), ticks


@dataclass
class Wiring:
    """What the probe found for one motor (None: not found, ``problem`` says why)."""

    direction: int | None = None
    encoder_sign: int | None = None
    spring_sign: int | None = None
    spring_offset_ticks: int | None = None
    problem: str | None = None
    moved_mm: tuple[float, float] = (0.0, 0.0)  # encoder travel of the + and - push
    spring_ticks: tuple[float, float] = (0.0, 0.0)  # ... and the spring's change

    def as_config(self) -> dict[str, int]:
        return {"direction": self.direction, "encoder_sign": self.encoder_sign, "spring_sign": self.spring_sign,
                "spring_offset_ticks": self.spring_offset_ticks}


def judge(plus: Push, minus: Push, limits: ProbeLimits, m_per_count: float) -> Wiring:
    """The signs and the spring's zero from the two pushes (pure: the known-answer tests feed it)."""
    moved = (plus.moved() * m_per_count * 1e3, minus.moved() * m_per_count * 1e3)
    found = Wiring(moved_mm=(round(moved[0], 2), round(moved[1], 2)),
                   spring_ticks=(plus.spring_change(), minus.spring_change()))
    least = 0.25 * limits.travel_m * 1e3
    if min(abs(moved[0]), abs(moved[1])) < least:
        found.problem = (f"the motor moved {moved[0]:+.1f} / {moved[1]:+.1f} mm under duty +/-{limits.duty:g} (at "
                         f"least {least:.1f} mm either way needed): stalled, unplugged, or its encoder silent")
        return found
    if np.sign(moved[0]) == np.sign(moved[1]):
        found.problem = "its encoder counted the same way under both duties: a broken encoder or cable"
        return found
    ends = [push.end_slope(m_per_count) for push in (plus, minus)]
    flat = [push.ended == "travel" and slope <= limits.flat_ticks for push, (slope, _) in zip((plus, minus), ends)]
    if flat[0] == flat[1]:
        found.problem = ("its spring went slack paying out either way: a dead spring sensor, or the tendon slack "
                         "over the whole travel" if flat[0] else
                         "its spring never went slack: the tendon was not paid out to slack (a longer travel, "
                         "or a spring sensor stuck changing)")
        return found
    paying_out, winding = (plus, minus) if flat[0] else (minus, plus)
    if abs(winding.spring_change()) < limits.changed_ticks:
        found.problem = (f"its spring changed by only {winding.spring_change():+.0f} ticks while winding in "
                         f"(at least {limits.changed_ticks:.0f} needed): a dead spring sensor or a loose tendon")
        return found
    found.encoder_sign = int(np.sign(moved[0]))
    found.direction = paying_out.duty_sign
    found.spring_sign = int(np.sign(winding.spring_change()))
    found.spring_offset_ticks = int(round(float(np.median(ends[0 if flat[0] else 1][1]))))
    return found


class OpenLoop:
    """Cycles of duty at the control rate through ``write_duty``: lockstep (the virtual arm) or paced on
    the wall clock. The backend is a MotorBoardBackend (or one that offers its probe surface)."""

    def __init__(self, backend, period_s: float, lockstep: bool, should_stop=lambda: False) -> None:  # noqa: ANN001
        self.backend, self.period_s, self.lockstep, self.should_stop = backend, period_s, lockstep, should_stop
        self._deadline = time.monotonic()
        backend.start_probe()  # until the backend is rewired with what was found

    def step(self, duty: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.backend.read()
        readings = self.backend.board_readings()
        self.backend.write_duty(duty)
        self.backend.advance(self.period_s)
        if not self.lockstep:
            self._deadline = max(self._deadline + self.period_s, time.monotonic() - self.period_s)
            time.sleep(max(0.0, self._deadline - time.monotonic()))
        return readings

    def hold(self, seconds: float, n: int) -> None:
        for _ in range(max(1, round(seconds / self.period_s))):
            self.step(np.zeros(n))


def push(cycles: OpenLoop, k: int, sign: int, limits: ProbeLimits, m_per_count: float, m_per_tick: float) -> Push:
    """Motor k at duty ``sign * limits.duty`` until its travel, its spring limit or its time ends it."""
    n = len(cycles.backend.duty)
    duty = np.zeros(n)
    duty[k] = sign * limits.duty
    result = Push(sign)
    for _ in range(max(1, round(limits.push_s / cycles.period_s))):
        counts, ticks, valid = cycles.step(duty)
        if not valid[k]:
            result.ended = "latched"
            break
        result.counts.append(float(counts[k]))
        result.ticks.append(float(ticks[k]))
        if cycles.should_stop():
            result.ended = "stopped"
            break
        if abs(result.moved()) * m_per_count >= limits.travel_m:
            result.ended = "travel"
            break
        if abs(result.spring_change()) * m_per_tick >= limits.spring_limit_m:
            result.ended = "spring"
            break
    else:
        result.ended = "time"
    cycles.hold(SETTLE_S, n)
    return result


def go_back(cycles: OpenLoop, k: int, went: Push, limits: ProbeLimits) -> None:
    """Motor k back to where ``went`` started: the other duty until its encoder is back across the start."""
    if not went.counts or went.moved() == 0.0:
        return
    n = len(cycles.backend.duty)
    duty = np.zeros(n)
    duty[k] = -went.duty_sign * limits.duty
    way = np.sign(went.moved())
    for _ in range(max(1, round(limits.push_s / cycles.period_s))):
        counts, _, valid = cycles.step(duty)
        if not valid[k] or cycles.should_stop() or (counts[k] - went.counts[0]) * way <= 0.0:
            break
    cycles.hold(SETTLE_S, n)


def probe(cycles: OpenLoop, config: Config, muscles: list[str], limits_of, m_per_count: float,  # noqa: ANN001
          m_per_tick: float, report=print) -> dict[str, Wiring]:
    """Each of ``muscles`` pushed both ways and brought back, one after the other; what each showed.
    ``limits_of(name)``: its ProbeLimits."""
    found: dict[str, Wiring] = {}
    for i, name in enumerate(muscles):
        if cycles.should_stop():
            break
        report(f"{name} ({i + 1} of {len(muscles)}): pushing it both ways ...")  # a line every few seconds
        k, limits = config.muscle_names.index(name), limits_of(name)
        pushes = []
        for sign in (+1, -1):
            went = push(cycles, k, sign, limits, m_per_count, m_per_tick)
            go_back(cycles, k, went, limits)
            pushes.append(went)
        found[name] = judge(*pushes, limits, m_per_count)
        report(describe(name, found[name]))
    return found


def describe(name: str, wiring: Wiring) -> str:
    if wiring.problem:
        return f"{name}: signs not found: {wiring.problem}"
    return (f"{name}: direction {wiring.direction:+d} (a positive duty {'lengthens' if wiring.direction > 0 else 'shortens'}"
            f"), encoder_sign {wiring.encoder_sign:+d}, spring_sign {wiring.spring_sign:+d}, spring_offset_ticks "
            f"{wiring.spring_offset_ticks} (moved {wiring.moved_mm[0]:+.1f} / {wiring.moved_mm[1]:+.1f} mm, spring "
            f"{wiring.spring_ticks[0]:+.0f} / {wiring.spring_ticks[1]:+.0f} ticks)")
