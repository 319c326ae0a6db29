"""Operator requests from other threads: bounded, coalesced, estop first, refused after the stop; and a
lost robot link that ends the run whatever the config says."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_config
from myod.registry import create_backend
from myod.events import State
from myod.control.loop import ControlLoop
from myod.control.params import ParamError
from myod.control.requests import MAX_GROUPS_PER_CYCLE, Busy, RequestQueue
from myod.safety.supervisor import CommandRejected


def test_the_queue_is_bounded_and_refuses_at_once():
    queue = RequestQueue(max_pending=4)
    accepted = [queue.submit("hold"), queue.submit("resume"), queue.submit("hold"), queue.submit("resume")]
    refused = queue.submit("hold")
    assert not any(f.done() for f in accepted)
    with pytest.raises(Busy, match="busy: 4 requests are waiting"):
        refused.result(timeout=0)
    assert queue.refused == 1
    estop = queue.submit("estop")  # never refused as busy
    assert not estop.done()
    estops, groups = queue.take()
    assert estops == [estop] and [g.action for g in groups] == ["hold", "resume", "hold", "resume"]


def test_requests_refused_by_an_estop_free_their_places_in_the_queue():
    """An E-stop refuses the waiting resumes: the queue has room again for exactly that many, not fewer
    (a queue that stays full after an E-stop answers every later request "busy")."""
    queue = RequestQueue(max_pending=4)
    resumes = [queue.submit("resume"), queue.submit("hold"), queue.submit("resume")]
    queue.refuse_waiting(("resume",), CommandRejected("estop"))
    assert all(f.exception(timeout=0) is not None for f in resumes[::2]) and not resumes[1].done()
    later = [queue.submit(action) for action in ("hold", "resume", "hold")]  # 1 + 3 = 4 waiting: all taken
    assert not any(f.done() for f in later)
    with pytest.raises(Busy, match="busy: 4 requests are waiting"):
        queue.submit("hold").result(timeout=0)


def test_consecutive_requests_are_merged_and_groups_per_cycle_are_bounded():
    queue = RequestQueue()
    for i in range(10):
        queue.submit("params", {"kappa": 0.1 + i / 100})
    queue.submit("params", {"tau": 30.0})
    for _ in range(5):
        queue.submit("reset")
    for action in ("hold", "resume") * 10:
        queue.submit(action)
    estops, groups = queue.take()
    assert not estops
    assert groups[0].params == {"kappa": 0.19, "tau": 30.0} and len(groups[0].futures) == 11
    assert groups[1].action == "reset" and len(groups[1].futures) == 5
    assert len(groups) == MAX_GROUPS_PER_CYCLE  # the rest waits for the next cycles
    later = []
    while True:
        _, more = queue.take()
        if not more:
            break
        assert len(more) <= MAX_GROUPS_PER_CYCLE
        later += more
    assert len(groups) + len(later) == 2 + 20


def test_close_fails_what_waits_and_what_comes():
    queue = RequestQueue()
    waiting, estop = queue.submit("reset"), queue.submit("estop")
    queue.close("the daemon has stopped")
    for future in (waiting, estop, queue.submit("hold"), queue.submit("estop")):
        with pytest.raises(Busy, match="the daemon has stopped"):
            future.result(timeout=0)


@pytest.fixture
def loop(direct_data):
    config = make_config(direct_data)
    backend = create_backend(config)
    yield ControlLoop(config, backend)
    backend.close()


def test_the_loop_carries_out_estop_first_and_merged_params_once(loop):
    loop.run(duration_s=0.1, lockstep=True)
    params = [loop.submit_params({"kappa": k}) for k in (0.5, 0.6, 0.7)]
    estop = loop.submit("estop")
    loop.step()
    assert estop.result(timeout=0) and loop.supervisor.state == State.ESTOP
    assert all(f.result(timeout=0)["kappa"] == 0.7 for f in params)
    assert loop.controller.kappa == 0.7
    assert loop.events.counts["params"] == 1  # one change, one event, one log line
    assert [e.message for e in loop.events.recent if e.kind == "params"] == ["parameters changed: kappa = 0.7"]
    with pytest.raises(CommandRejected, match="unknown action 'jump'; one of"):
        loop.submit("jump").result(timeout=0)
    with pytest.raises(CommandRejected, match="unknown action"):
        loop.submit("x" * 10_000).result(timeout=0)


@pytest.mark.parametrize("changes", [{"kappa": 0.9, "tau": 0}, {"tau": 10, "kappa": float("nan")},
                                     {"r": 0.01, "zeta": 1}, {"bias": 0.5, "kappa": "big"}])
def test_a_change_with_one_bad_value_changes_nothing(loop, changes):
    loop.run(duration_s=0.1, lockstep=True)
    before = loop.params()
    with pytest.raises(ParamError):  # refused at once, from any thread ...
        loop.submit_params(changes)
    loop.run(duration_s=0.05, lockstep=True)
    with pytest.raises(ParamError):  # ... and by the loop itself
        loop.apply_params(changes)
    loop.run(duration_s=0.05, lockstep=True)
    assert loop.params() == before and "params" not in loop.events.counts


def test_after_shutdown_nothing_but_a_refusal(loop):
    loop.run(duration_s=0.1, lockstep=True)
    pending = loop.submit("hold")
    loop.supervisor.shutdown(loop.stats.robot_time_s)
    loop.step()
    with pytest.raises(CommandRejected, match="shutting down"):
        pending.result(timeout=0)
    loop.shutdown(lockstep=True)
    with pytest.raises(Busy, match="stopped"):
        loop.submit("clear_fault").result(timeout=0)
    assert np.abs(loop.watchdog.last).max() < 0.2


def test_a_lost_link_ends_the_run_in_fault_even_with_safety_off(direct_data):
    config = make_config(direct_data, **{"safety.enabled": False})
    backend = create_backend(config)
    lost_after = [30]

    def link_lost():
        lost_after[0] -= 1
        return "robot link lost (send: Broken pipe)" if lost_after[0] <= 0 else None

    backend.link_lost = link_lost
    loop = ControlLoop(config, backend)
    loop.run(duration_s=5.0, lockstep=True)
    assert loop.stats.steps == 30 and loop.link_lost.startswith("robot link lost")
    assert loop.supervisor.state == State.FAULT and "Broken pipe" in loop.supervisor.reason
    fault = loop.events.recent[-1]
    assert fault.kind == "state" and fault.time == pytest.approx(0.29)  # the 30th cycle, on the robot's clock
    steps = loop.stats.steps
    loop.shutdown(lockstep=True)
    assert loop.stats.steps == steps  # nothing to ramp through a dead link
    backend.close()



def test_wiring_diagnosis_on_synthetic_patterns_with_a_known_answer():
    """Random 'model' patterns; the 'robot' is the model (no finding), the model with two muscles swapped
    (jogs and readings relabelled: the swap is named), or with one pattern negated (a reversed motor)."""
    from myod.bringup.wiring import STEP, Response, diagnose

    rng = np.random.default_rng(7)
    names = [f"m{i}" for i in range(6)]
    ds = rng.normal(size=(6, 6))
    idx = np.arange(6)

    def responses(patterns) -> dict:
        return {n: Response(dl=np.where(idx == k, STEP, 0.0), ds=patterns[k], s_spread=0.01)
                for k, n in enumerate(names)}

    model = responses(ds)
    assert diagnose(responses(ds), model, idx) == []
    order = np.array([0, 1, 4, 3, 2, 5])  # m2 and m4 swapped
    found = diagnose(responses(ds[order][:, order]), model, idx)
    assert len(found) == 1 and "m2 and m4 look swapped" in found[0]
    reversed_ = ds.copy()
    reversed_[3] *= -1
    found = diagnose(responses(reversed_), model, idx)
    assert len(found) == 1 and "m3: the springs answered the opposite way" in found[0]
    still = responses(ds)
    still["m1"] = Response(dl=np.zeros(6), ds=ds[1], s_spread=0.01)
    assert any("m1: its length reading did not follow" in f for f in diagnose(still, model, idx))
    # A run stopped after four jogs (a trip on a busy machine): those four judged, the rest named unchecked.
    unchecked = ["m4: not checked (the run stopped before it)", "m5: not checked (the run stopped before it)"]
    assert diagnose({n: model[n] for n in names[:4]}, model, idx) == unchecked
    order = np.array([0, 2, 1, 3, 4, 5])  # m1 and m2 swapped, both among the four
    swapped = responses(ds[order][:, order])
    found = diagnose({n: swapped[n] for n in names[:4]}, model, idx)
    assert found[:2] == unchecked and len(found) == 3 and "m1 and m2 look swapped" in found[2], found


def run_for(loop, seconds: float) -> list:
    cycles: list = []
    loop.run(duration_s=seconds, lockstep=True, on_cycle=cycles.append)
    return cycles


def test_jog_while_paused_moves_one_set_point_through_the_watchdog(loop):
    """The TUI's jog: only while PAUSED, one muscle towards its goal at 0.5 l/s, the others where they
    were held, never paid out below the tension floor; leaving PAUSED ends it."""
    names = loop.config.muscle_names
    biceps, front = names.index("biceps"), names.index("shoulder_front")
    run_for(loop, 2.0)
    with pytest.raises(CommandRejected, match="only while PAUSED"):
        refused = loop.submit_jog("biceps", -0.3)
        loop.step()
        refused.result(timeout=0)
    loop.submit("hold")
    loop.step()
    held = loop.watchdog.last
    for muscle, to, why in (("bicep", -0.3, "muscle must be one of"), ("biceps", 1.5, r"in \[-1, 1\]"),
                            ("biceps", "x", "a number"), (["biceps"], 0.1, "muscle must be one of"),
                            ("biceps", True, "a number")):
        with pytest.raises(CommandRejected, match=why):
            loop.submit_jog(muscle, to).result(timeout=0)  # refused at once, nothing queued
    goal = held[biceps] - 0.3
    reply = loop.submit_jog("biceps", goal)
    cycles = run_for(loop, 0.3)
    assert "jogging biceps" in reply.result(timeout=0)
    assert abs(cycles[-1].command.setpoint[biceps] - held[biceps]) == pytest.approx(0.5 * 0.29, abs=0.011)
    run_for(loop, 1.0)
    now = loop.watchdog.last
    assert now[biceps] == pytest.approx(goal, abs=1e-9)
    others = np.arange(len(names)) != biceps
    assert np.array_equal(now[others], held[others])  # the others held where they were
    # Paying shoulder_front out to l = 1 would slacken it: the release block stops the jog short.
    loop.submit_jog("shoulder_front", 1.0)
    cycles = run_for(loop, 4.0)
    assert max(c.command.setpoint[front] for c in cycles) < 0.8
    assert min(c.measurement.s[front] for c in cycles) >= -0.5 * loop.config.sensors.alpha - 0.03
    assert loop.supervisor.state == State.PAUSED
    loop.submit("resume")
    loop.step()
    loop.submit("hold")
    loop.step()
    before = loop.watchdog.last
    run_for(loop, 0.5)
    assert np.array_equal(loop.watchdog.last, before)  # resuming ended the jogs: paused again, nothing moves


@pytest.mark.parametrize("to, ok", [(-1.0, True), (1.0, True), (-1.0001, False), (1.0001, False), (-2.0, False),
                                    (float("nan"), False)])
def test_a_jog_goal_must_lie_in_the_calibrated_range(loop, to, ok):
    """Beyond l = -1 only the reflex may go; the ends themselves may be jogged to."""
    if ok:
        assert loop.submit_jog("biceps", to) is not None
    else:
        with pytest.raises(CommandRejected, match=r"in \[-1, 1\]"):
            loop.submit_jog("biceps", to).result(timeout=0)


@pytest.mark.parametrize("changes", [[("kappa", 0.5)], "kappa=0.5", {}, None])
def test_a_change_that_is_not_a_mapping_of_parameters_is_refused(loop, changes):
    with pytest.raises(ParamError, match="expected a JSON object of parameters"):
        loop.submit_params(changes)


def test_the_bounds_themselves_are_accepted():
    from myod.control.params import BOUNDS, validate

    for name, bound in BOUNDS.items():
        assert validate({name: bound.low}) == {name: bound.low}
        assert validate({name: bound.high}) == {name: bound.high}
        with pytest.raises(ParamError, match="is outside"):
            validate({name: bound.high * 1.0001 + 1e-9})


def test_myod_jog_moves_one_muscle_at_its_speed_and_holds_the_others_home(loop):
    """``myod jog``'s set-point source in the loop: one muscle to its goal at the given speed, every other
    muscle at the safe posture (l = 0), arrived when it is there."""
    from myod.control.jog import Jog, jog_goal

    names = loop.config.muscle_names
    goal = jog_goal(None, -0.4)
    jog = loop.source = Jog(names, "biceps", goal, 0.8, loop.period_s)
    cycles = run_for(loop, 0.25)
    biceps = names.index("biceps")
    assert cycles[-1].command.setpoint[biceps] == pytest.approx(-0.8 * 0.25, abs=1e-9) and not jog.arrived
    run_for(loop, 0.5)
    assert jog.arrived and loop.watchdog.last[biceps] == pytest.approx(goal)
    others = np.arange(len(names)) != biceps
    assert np.abs(loop.watchdog.last[others]).max() < 0.05  # (the watchdog may take one up a little)
    up = Jog(names, "triceps", 0.4, 0.8, loop.period_s)  # the other way: limited just the same
    assert [round(up(None, None)[names.index("triceps")], 9) for _ in range(3)] == [0.008, 0.016, 0.024]
    assert jog_goal(0.3, None) == 0.3 and jog_goal(None, 1.0) == 1.0 and jog_goal(-1.0, 0.5) == -1.0
    for by, to in ((None, None), (1.01, None), (None, -1.01)):
        with pytest.raises(ValueError, match="outside the calibrated range"):
            jog_goal(by, to)


def test_the_shutdown_is_an_event_at_the_robots_time(loop):
    loop.run(duration_s=0.3, lockstep=True)
    at = loop.stats.robot_time_s
    loop.shutdown(lockstep=True)
    assert [e.time for e in loop.events.recent if e.kind == "state" and e.message.endswith("shutdown")] == [at]


def test_the_start_is_an_event_at_the_first_cycles_robot_time(loop):
    cycle = loop.step()
    started = [e for e in loop.events.recent if e.kind == "state" and e.message.endswith("started")]
    assert [e.time for e in started] == [cycle.measurement.time] and isinstance(started[0].time, float)


def test_an_estop_refuses_what_still_waits_in_the_queue_too(direct_data):
    """More requests than one cycle serves (MAX_GROUPS_PER_CYCLE), then an E-stop: the clear_fault still
    waiting for a later cycle was asked before the E-stop took effect, and is refused too."""
    loop = ControlLoop(make_config(direct_data), create_backend(make_config(direct_data)))
    loop.run(duration_s=0.5, lockstep=True)
    futures = [loop.submit(a) for a in ("reset", "hold") * MAX_GROUPS_PER_CYCLE + ("clear_fault", "resume")]
    loop.submit("estop")
    for _ in range(4):
        loop.step()
    assert loop.supervisor.state is State.ESTOP
    for future in futures[-2:]:
        with pytest.raises(CommandRejected, match="an E-stop came at the same time"):
            future.result(timeout=0)


@pytest.mark.parametrize("before", [True, False])
def test_an_estop_is_final_within_its_cycle(direct_data, before):
    """clear_fault, resume and reset in the same cycle as an E-stop, asked before or after it: it stays
    ESTOP, and the refusal says why; a clear_fault sent once the E-stop took effect does clear it."""
    loop = ControlLoop(make_config(direct_data), create_backend(make_config(direct_data)))
    loop.run(duration_s=0.5, lockstep=True)
    others = ["clear_fault", "resume", "reset", "clear_fault"]
    futures = [loop.submit(a) for a in others] if before else []
    estop = loop.submit("estop")
    futures += [] if before else [loop.submit(a) for a in others]
    loop.step()
    loop.step()
    assert estop.result(timeout=0) and loop.supervisor.state is State.ESTOP
    for action, future in zip(others, futures):
        if action == "reset":
            assert future.result(timeout=0) == "controller reset: C = 0"  # allowed: it changes no state
        else:
            with pytest.raises(CommandRejected, match="an E-stop came at the same time"):
                future.result(timeout=0)
    later = loop.submit("clear_fault")
    loop.step()
    assert later.result(timeout=0) and loop.supervisor.state is State.PAUSED


@pytest.mark.parametrize("trip_at", [30, 80, 140])
def test_check_wiring_reports_what_it_checked_when_a_trip_cuts_a_jog_short(direct_data, trip_at):
    """On a loaded machine a trip (overruns, say) can end a jog before it arrives: check-wiring then says
    which muscles were not checked instead of crashing (it raised AttributeError on a cycle list holding
    None). The trip is made at a known cycle: before the first jog arrives, during it, after one muscle."""
    from myod.bringup.wiring import responses

    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))

    def trip_then_stop() -> bool:
        if loop.stats.steps == trip_at:
            loop.supervisor.trip("20 loop overruns within 1 s", loop.stats.robot_time_s)
        return False

    found = responses(loop, lockstep=True, should_stop=trip_then_stop)
    assert loop.supervisor.state is State.SAFE_HOLD and len(found) < len(config.muscles)
    assert all(len(r.dl) == len(config.muscles) for r in found.values())  # what was checked is whole
