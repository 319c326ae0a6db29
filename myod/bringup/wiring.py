"""``myod check-wiring``: shorten each tendon a little in turn and check that the arm answers the way its
model says it should.

Why against a model: a muscle's motor and spring sensor usually share a board channel, so with two
channels' IDs swapped, jogging "biceps" moves the triceps motor *and* reads the triceps spring: "its
own" spring responds and nothing looks wrong locally. What does look wrong is the pattern: the change of
every spring when one tendon is shortened. The virtual arm (the model of this arm, run in the same
process, lockstep) gives the expected pattern of every muscle; the robot's pattern for each jogged muscle
is compared with all of them (correlation):

- best matched by another muscle's pattern: the two are swapped (IDs in the config, or cables);
- anti-correlated with its own: the motor turns the wrong way (motor-board profile: ``direction``);
- the host's length reading did not follow the set point: the motor does not move;
- its own spring reading did not change at all where the model's changes: a dead spring sensor.

Each jog goes through the loop and watchdog of ``myod run`` (``myod.control.jog``), the others holding the safe
posture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from myod.control.jog import Jog
from myod.control.loop import ControlLoop

STEP = -0.2  # l units: shorten by a fifth of the half range
HOLD_S = 0.6


@dataclass
class Response:
    dl: np.ndarray  # change of every connected muscle's l while jogged
    ds: np.ndarray  # ... and of every spring s
    s_spread: float  # how much the jogged muscle's own spring reading varied at all


def responses(loop: ControlLoop, *, lockstep: bool, should_stop=lambda: False) -> dict[str, Response]:
    """Jog every connected muscle by STEP and back, one at a time; what changed while each was jogged."""
    names = [m.name for m in loop.config.muscles if m.connected]
    idx = loop._connected_idx
    found: dict[str, Response] = {}
    for k, name in enumerate(names):
        if should_stop() or loop.supervisor.ramping_home:
            break
        before = _settle(loop, Jog(names, name, 0.0, 1.0, loop.period_s), lockstep, should_stop)
        after = _settle(loop, Jog(names, name, STEP, 1.0, loop.period_s), lockstep, should_stop) if before else []
        if not after:  # stopped or tripped before the jog arrived (a loaded machine): not checked
            break
        own = np.array([c.measurement.s[idx][k] for c in after[-30:]])
        found[name] = Response(dl=_mean_l(after) - _mean_l(before), ds=_mean_s(after) - _mean_s(before),
                               s_spread=float(own.max() - own.min()))
        _settle(loop, Jog(names, name, 0.0, 1.0, loop.period_s), lockstep, should_stop)
    loop.source = None
    return found


def _settle(loop: ControlLoop, jog: Jog, lockstep: bool, should_stop) -> list:
    """Run ``jog`` until it has arrived and held for HOLD_S; the cycles of the hold (none if the run
    stopped or tripped before the jog arrived)."""
    loop.source = jog
    cycles, arrived = [], [None]

    def record(cycle) -> None:  # noqa: ANN001
        if jog.arrived:
            if arrived[0] is None:
                arrived[0] = cycle.measurement.time
            cycles.append(cycle)

    def done() -> bool:
        return should_stop() or loop.supervisor.ramping_home or (
            arrived[0] is not None and loop.stats.robot_time_s - arrived[0] >= HOLD_S)

    loop.run(lockstep=lockstep, should_stop=done, on_cycle=record)
    return cycles


def _mean_l(cycles: list) -> np.ndarray:
    return np.mean([c.measurement.l for c in cycles], axis=0)


def _mean_s(cycles: list) -> np.ndarray:
    return np.mean([c.measurement.s for c in cycles], axis=0)


def diagnose(robot: dict[str, Response], model: dict[str, Response], connected_idx: np.ndarray,
             margin: float = 0.05, max_swaps: int = 3) -> list[str]:
    """Findings, each naming the muscles and the fix; empty if the wiring looks right.

    A swap relabels readings too (the "biceps" slot then reports the triceps spring), so a swap (a, b) is
    judged as a whole: the model's patterns, muscles a and b exchanged both as the one jogged and among
    the readings, must fit every jog better than the patterns as they are (mean correlation, by more than
    ``margin``). Up to ``max_swaps`` swaps are found one after the other."""
    names = [n for n in model if n in robot]  # the jogged ones (all, unless the run stopped early)
    findings = [f"{n}: not checked (the run stopped before it)" for n in model if n not in robot]
    n = len(names)
    slot = np.array([list(model).index(name) for name in names], dtype=int)  # its place among the readings
    ds_robot = np.array([robot[name].ds[connected_idx] for name in names])
    ds_model = np.array([model[name].ds[connected_idx] for name in names])
    for k, name in enumerate(names):
        if not robot[name].dl[connected_idx][slot[k]] < 0.5 * STEP:  # it should have shortened by about STEP
            findings.append(f"{name}: its length reading did not follow the set point: the motor does not move "
                            "(stalled, unplugged, or its commands go elsewhere)")
        elif robot[name].s_spread == 0.0 and abs(ds_model[k, slot[k]]) > 0.005:
            findings.append(f"{name}: its spring reading did not change at all: a dead spring sensor "
                            "(or its cable)")
    order = np.arange(n)  # order[k]: the jogged muscle that slot k really is

    def fit(order: np.ndarray) -> np.ndarray:
        readings = np.arange(len(connected_idx))  # the readings relabelled as ``order`` says, the rest as they are
        readings[slot] = slot[order]
        return np.array([_corr(ds_robot[k], ds_model[order[k]][readings]) for k in range(n)])

    for _ in range(max_swaps):
        now = fit(order).mean()
        best, best_score = None, now + margin
        for a in range(n):
            for b in range(a + 1, n):
                trial = order.copy()
                trial[[a, b]] = trial[[b, a]]
                score = fit(trial).mean()
                if score > best_score:
                    best, best_score = (a, b), score
        if best is None:
            break
        a, b = best
        order[[a, b]] = order[[b, a]]
        findings.append(f"{names[a]} and {names[b]} look swapped (their IDs in the config, or their cables): the "
                        f"springs answer every jog as the model does with the two exchanged (mean correlation "
                        f"{now:+.2f} -> {best_score:+.2f})")
    for k, corr in enumerate(fit(order)):
        if corr < -0.5:
            findings.append(f"{names[k]}: the springs answered the opposite way (correlation {corr:+.2f} with its "
                            "model): the motor turns the wrong way; motor-board profile: flip the sign of "
                            f"motor_board.direction for {names[k]}")
    return findings


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    denominator = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(a @ b) / denominator if denominator > 0 else 0.0
