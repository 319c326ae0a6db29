"""The fault-injection matrix: for each fault the reaction, the event, and the safe posture it ends in;
and proof that the hostile sequence does dislocate the shoulder with the watchdog off.

On the default calibration (+-12 mm of travel against 15 mm of pretension) no command can slacken a
tendon, so "no dislocation" cannot fail there: those tests check the posture the arm is held in instead,
and the dislocation checks run on calibrations loose enough to fail (LOOSE, WIDE), each with its control."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from conftest import VirtualClock, make_config
from myod.registry import create_backend
from myod.events import State
from myod.control.loop import ControlLoop
from myod.safety.supervisor import CommandRejected


def rig(data, **changes):
    config = make_config(data, **changes)
    backend = create_backend(config)
    return ControlLoop(config, backend), backend


def release_everything(loop):
    """A hostile controller: every motor pays out its tendon as far as it may, always."""
    loop.controller.step = lambda x: np.ones(len(x))


def break_motors(backend, muscles):
    """These motors run out to their end of travel whatever they are told (behind the watchdog's back)."""
    command, broken = backend.arm.command, np.isin(np.arange(11), muscles)
    backend.arm.command = lambda target: command(np.where(broken, np.inf, target))


def dislocations(backend) -> int:
    return backend.ground_truth()["dislocations"]


def held_at(loop) -> float:
    """The robot time the loop entered its present state (what the event log and the summary show)."""
    return next(e.time for e in reversed(loop.events.recent) if e.kind == "state")


def held_home(loop) -> bool:
    """The safe posture reached: every set point at l = 0 (each tendon at pretension in the neutral pose)."""
    return bool(np.abs(loop.watchdog.last).max() < 1e-9)


# The hostile test needs a calibration under which releasing a motor really slackens its tendon:
# +-40 mm of travel against 15 mm of pretension.
LOOSE = {"backend.options.motor_half_range_m": 0.04, "backend.options.two_joint_half_range_m": 0.04}


def test_hostile_release_dislocates_the_shoulder_without_the_watchdog(direct_data):
    loop, backend = rig(direct_data, **LOOSE, **{"safety.enabled": False})
    release_everything(loop)
    loop.run(duration_s=3.0, lockstep=True)
    assert dislocations(backend) >= 1  # so the check below can fail
    assert loop.supervisor.state == State.RUNNING  # nothing noticed


def test_hostile_release_is_caught_by_the_watchdog(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    release_everything(loop)
    blocked = set()
    loop.events.listeners.append(lambda e: blocked.add(e.muscle) if e.kind == "release_blocked" else None)
    springs, flags = [], []

    def on_cycle(c) -> None:
        springs.append(backend.arm.spring_deflection())
        flags.append((c.flags.release_blocked, loop.watchdog.release_blocked.copy()))

    loop.run(duration_s=5.0, lockstep=True, on_cycle=on_cycle)
    assert dislocations(backend) == 0
    assert {"shoulder_front", "shoulder_back", "shoulder_lat", "shoulder_med"} <= blocked
    assert np.min(springs) > 0.0  # no tendon ever went slack: paying out stopped in time
    # What each cycle's record says (the state message, the TUI's "blocked") is what the watchdog did
    # that cycle, kept as it was.
    assert all(np.array_equal(recorded, now) for recorded, now in flags)
    names = loop.config.muscle_names
    assert {names[i] for recorded, _ in flags for i in np.flatnonzero(recorded)} == blocked


def test_persistent_slack_trips_safe_hold(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    loop.run(duration_s=0.5, lockstep=True)
    # Three motors around the shoulder (front, lateral, back) run out to their end of travel whatever
    # they are told (behind the watchdog's back): their tendons stay slack despite the reflex, and it
    # must notice them slack at once.
    break_motors(backend, [0, 2, 4])
    loop.run(duration_s=1.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "slack at once" in loop.supervisor.reason
    assert 0.5 < held_at(loop) < 1.5  # after the motors broke, on the robot's clock
    assert loop.events.counts["reflex"] >= 3 and dislocations(backend) == 0
    assert 0.0 < loop.stats.slack_fraction < 1.0  # the summary counts the cycles with a slack tendon
    with pytest.raises(CommandRejected, match="clear_fault first"):
        loop.command("resume")


def test_a_single_slack_tendon_gets_the_reflex_and_the_run_goes_on(direct_data):
    """One muscle's output stuck at "pay out" (l = +1 leaves its spring below the slack level): the
    reflex takes that tendon up each time, and DEP goes on driving the rest of the arm."""
    loop, backend = rig(direct_data)
    real_step = loop.controller.step

    def one_hostile(x):
        y = real_step(x)
        y[0] = 1.0  # shoulder_front always released
        return y

    loop.controller.step = one_hostile
    reflexes = []
    loop.events.listeners.append(lambda e: reflexes.append(e) if e.kind == "reflex" else None)
    trace = []
    loop.run(duration_s=10.0, lockstep=True,
             on_cycle=lambda c: trace.append((c.measurement.s[0], c.command.setpoint[0], c.y is not None)))
    s, setpoint, controlled = map(np.array, zip(*trace))
    assert loop.supervisor.state == State.RUNNING, loop.supervisor.reason
    assert controlled.all()  # DEP drove every cycle: the run went on
    assert reflexes and {e.muscle for e in reflexes} >= {"shoulder_front"}
    slack = s < loop.watchdog.slack_level
    assert slack.any() and slack.mean() < 0.05  # it did go slack, and was taken up each time
    for k in np.flatnonzero(slack[1:] & ~slack[:-1]) + 1:  # each time it goes slack: shortened at once
        assert setpoint[k + 5] < setpoint[k], k


def test_nan_sensors_hold_then_trip(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=1.0, lockstep=True)
    read = backend.read

    def broken():
        m = read()
        m.x[4] = np.nan
        return m

    backend.read = broken
    loop.run(duration_s=0.5, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD
    assert "no valid sensor data from shoulder_back" in loop.supervisor.reason
    assert loop.stats.invalid_cycles >= 10
    backend.read = read
    assert loop.command("clear_fault").startswith("cleared") and loop.command("resume") == "running"
    assert loop.step().y is not None


@pytest.mark.realtime
def test_loop_stall_trips_safe_hold(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=1.0, on_cycle=lambda c: time.sleep(0.03) if c.index > 5 else None)
    assert loop.stats.overruns >= 20
    assert loop.supervisor.state == State.SAFE_HOLD and "overruns" in loop.supervisor.reason
    assert 0.0 < held_at(loop) <= loop.stats.robot_time_s


def on_a_virtual_clock(data, **changes):
    """A real-time loop (deadlines, sleeps, overruns, freezes) on a clock that only the loop's sleeps and
    the test move: its timing rules tested exactly, whatever the machine's load."""
    clock = VirtualClock()
    config = make_config(data, **changes)
    backend = create_backend(config)
    return ControlLoop(config, backend, clock=clock, sleep=clock.sleep), backend, clock


@pytest.mark.parametrize("slow_every", [1, 6])
def test_overruns_fault_overruns_within_one_second_trip_safe_hold(direct_data, slow_every):
    """From cycle 10 on, one cycle in ``slow_every`` takes 30 ms (three periods at 100 Hz). Every cycle
    slow: the 20th overrun (``overruns_fault``), 0.6 s after the first, trips SAFE_HOLD and the arm goes
    home. One in six: 12 overruns a second, counted, never 20 within one second: the run goes on (300
    cycles, 4 s on the clock, so a window wider than one second would trip it)."""
    loop, backend, clock = on_a_virtual_clock(direct_data)
    seen = []

    def on_cycle(cycle) -> None:
        seen.append((cycle.state, loop.stats.overruns))
        if cycle.index >= 10 and cycle.index % slow_every == 0:
            clock.now += 0.03

    loop.run(duration_s=3.0, on_cycle=on_cycle)
    if slow_every == 1:
        first_held = next(i for i, (state, _) in enumerate(seen) if state != "RUNNING")
        assert seen[first_held] == ("SAFE_HOLD", 20)  # tripped at the 20th overrun, not before or after
        assert loop.supervisor.reason.startswith("20 loop overruns within 1 s: this machine cannot keep 100 Hz now; ")
        assert "process.realtime_priority" in loop.supervisor.reason
        assert held_home(loop)
    else:
        assert {state for state, _ in seen} == {"RUNNING"}
        assert loop.stats.overruns == 48  # each one counted: every 6th of cycles 10-299


def test_a_real_time_shutdown_ramps_home_on_the_clock(direct_data):
    """Stopping a real-time run ramps to the safe posture at the loop's rate: hold_ramp_s on the clock,
    not in one burst of cycles (which would be a step on the robot)."""
    loop, backend, clock = on_a_virtual_clock(direct_data)
    loop.run(duration_s=8.0)  # DEP moves the arm: set points away from home
    assert np.abs(loop.watchdog.last).max() > 0.05
    started = clock.now
    loop.shutdown()
    assert held_home(loop)
    assert clock.now - started >= loop.config.safety.hold_ramp_s


def test_operator_commands_and_their_refusals(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=1.0, lockstep=True)
    assert loop.command("hold").startswith("paused")
    C = loop.controller.C.copy()
    loop.run(duration_s=0.5, lockstep=True)
    assert np.array_equal(C, loop.controller.C)  # frozen
    assert loop.command("reset") == "controller reset: C = 0" and not loop.controller.C.any()
    assert loop.command("resume") == "running"
    with pytest.raises(CommandRejected, match="nothing to clear"):
        loop.command("clear_fault")
    with pytest.raises(CommandRejected, match="unknown action"):
        loop.command("jump")
    loop.command("estop")
    assert held_at(loop) == loop.stats.robot_time_s  # the operator's command, when it came
    loop.run(duration_s=2.0, lockstep=True)
    assert loop.supervisor.state == State.ESTOP and np.allclose(loop.watchdog.last, 0.0)  # safe posture
    with pytest.raises(CommandRejected):
        loop.command("hold")
    future = loop.submit("clear_fault")  # as another thread would
    loop.step()
    assert future.result(timeout=1).startswith("cleared") and loop.supervisor.state == State.PAUSED


# -- the CAN faults, on the default (sim-can) backend --------------------------------------------------
@pytest.fixture
def can_rig(default_data):
    loop, backend = rig(default_data)
    loop.run(duration_s=1.0, lockstep=True)
    yield loop, backend, backend.emulator
    backend.close()


def test_silent_board_trips_safe_hold(can_rig):
    loop, backend, emulator = can_rig
    emulator.faults.silent_boards = {0}
    loop.run(duration_s=3.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "shoulder_front" in loop.supervisor.reason
    assert held_home(loop)


def test_board_reboot_trips_safe_hold_naming_the_board(can_rig):
    loop, backend, emulator = can_rig
    emulator.reboot(1)
    loop.run(duration_s=2.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD
    assert "board 1 rebooted" in loop.supervisor.reason
    assert loop.events.counts["backend"] == 1  # each new fault once, not every cycle
    assert held_home(loop)
    loop.command("clear_fault")  # re-arms the board
    loop.run(duration_s=0.2, lockstep=True)
    loop.command("resume")
    loop.run(duration_s=0.5, lockstep=True)
    assert loop.supervisor.state == State.RUNNING and backend.faults() == []


def test_corrupt_frames_are_survived(can_rig):
    loop, backend, emulator = can_rig
    emulator.faults.corrupt_probability = 0.1
    loop.run(duration_s=5.0, lockstep=True)
    counters = backend.health()["counters"]
    assert counters["out_of_range"] + counters["wrong_length"] + counters["unknown_id"] > 100
    assert loop.supervisor.state == State.RUNNING and loop.stats.motion_amplitude > 0.1  # DEP drove on


def test_bus_off_trips_safe_hold(can_rig):
    loop, backend, emulator = can_rig
    emulator.bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    loop.run(duration_s=1.5, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "bus-off" in loop.supervisor.reason
    assert 1.0 < held_at(loop) < 2.5 and held_home(loop)


def test_estop_reaches_the_boards(can_rig):
    loop, backend, emulator = can_rig
    loop.command("estop")
    loop.run(duration_s=1.5, lockstep=True)
    assert all(b.latched for b in emulator.boards) and loop.supervisor.state == State.ESTOP
    assert np.all(emulator.arm.spring_deflection() > 0.004) and held_home(loop)
    loop.command("clear_fault")
    loop.run(duration_s=0.3, lockstep=True)
    assert backend.faults() == [] and not any(b.latched for b in emulator.boards)


# +-20 mm of travel against 15 mm of pretension: paying a tendon out can slacken it, so the watchdog has
# work to do (on the default +-12 mm it never has: the same run with the watchdog off has no slack either).
WIDE = {"backend.options.motor_half_range_m": 0.02}


@pytest.mark.slow
def test_ten_minutes_of_the_free_arm_without_a_dislocation(direct_data):
    loop, backend = rig(direct_data, **WIDE)
    loop.run(duration_s=600.0, lockstep=True)
    assert loop.supervisor.state == State.RUNNING, loop.supervisor.reason
    assert dislocations(backend) == 0 and loop.stats.motion_amplitude > 0.3  # DEP drove it all along
    # The control, the same ten minutes with the watchdog off: three times the cycles with a slack tendon
    # (7.1 % against 2.3 %). This head never dislocates in that time either (its joint is held by a spring).
    control, _ = rig(direct_data, **WIDE, **{"safety.enabled": False})
    control.run(duration_s=600.0, lockstep=True)
    assert loop.stats.slack_fraction < 0.04 and control.stats.slack_fraction > 0.05
    assert loop.events.counts["reflex"] > 100


def test_only_the_reflex_may_shorten_beyond_the_controllers_range(direct_data):
    """The controller's set points stay in [-1, 1]; a slack tendon at l = -1 is still taken up, down to
    -1 - safety.reflex_reach (the motor's travel beyond the calibrated range is there for that)."""
    from myod.backend import Measurement
    from myod.safety.watchdog import Watchdog

    config = make_config(direct_data, **{"safety.reflex_reach": 0.5})
    watchdog = Watchdog(config)
    n = len(config.muscles)
    slack = np.full(n, 0.0)
    slack[0] = -config.sensors.alpha  # muscle 0 has no tension at all
    at_limit = Measurement(0.0, np.full(n, -1.0), slack, np.full(n, -1.0), np.ones(n, dtype=bool))
    for _ in range(100):
        command, _ = watchdog.filter(np.full(n, -5.0), at_limit)  # the controller asks for far too much
    assert command.setpoint[1:].min() == -1.0
    assert command.setpoint[0] == pytest.approx(-1.5)


# -- each trip and the ramp, as the operator sees them ------------------------------------------------
def test_one_tendon_slack_for_slack_fault_s_despite_the_reflex_trips_safe_hold(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    loop.source = lambda x, m: np.zeros(len(x))  # every other tendon at its zero (DEP on this calibration
    loop.run(duration_s=0.5, lockstep=True)      # slackens several itself: the test below)
    break_motors(backend, [0])
    states = []
    loop.run(duration_s=4.0, lockstep=True, on_cycle=lambda c: states.append(loop.supervisor.state))
    assert loop.supervisor.state == State.SAFE_HOLD
    assert loop.supervisor.reason == "shoulder_front slack for 3 s despite the reflex"
    held = states.index(State.SAFE_HOLD) * loop.period_s
    assert 3.0 <= held <= 3.5  # after slack_fault_s of slack (its debounce and the reflex come first)
    assert loop.events.counts["reflex"] >= 1 and dislocations(backend) == 0


def test_a_trip_while_paused_still_holds_the_safe_posture(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    loop.run(duration_s=0.5, lockstep=True)
    loop.command("hold")  # the controller is frozen, but the tendons are still watched
    break_motors(backend, [0, 2, 4])
    loop.run(duration_s=1.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "slack at once" in loop.supervisor.reason
    with pytest.raises(CommandRejected, match="clear_fault first"):
        loop.command("resume")


def without_data(read, muscles=slice(None)):
    def broken():
        m = read()
        m.valid[muscles] = False
        return m
    return broken


def test_long_loss_of_all_sensor_data_ends_in_fault(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=0.5, lockstep=True)
    limit = loop.config.safety.invalid_cycles_fault
    backend.read = without_data(backend.read)
    states = [loop.step() and loop.supervisor.state for _ in range(10 * limit + 5)]
    assert states[limit - 2] == State.RUNNING and states[limit - 1] == State.SAFE_HOLD  # first: hold
    assert states[10 * limit - 2] == State.SAFE_HOLD and states[10 * limit - 1] == State.FAULT  # then: fault
    assert loop.supervisor.reason == f"no valid sensor data from any muscle for {10 * limit} cycles"
    # The events carry the robot time at which it happened.
    times = [e.time for e in loop.events.recent if e.kind == "state"][-2:]
    assert times == pytest.approx([0.5 + (limit - 1) * loop.period_s, 0.5 + (10 * limit - 1) * loop.period_s])
    # Cleared with the data still missing: the count starts over, and trips again after limit cycles.
    loop.command("clear_fault")
    states = [loop.step() and loop.supervisor.state for _ in range(limit)]
    assert states[limit - 2] == State.PAUSED and states[limit - 1] == State.SAFE_HOLD


def test_long_loss_of_one_muscle_holds_but_is_no_fault(direct_data):
    """The control: one board silent is a SAFE_HOLD (the rest of the robot still answers), not a FAULT."""
    loop, backend = rig(direct_data)
    loop.run(duration_s=0.5, lockstep=True)
    backend.read = without_data(backend.read, 4)
    loop.run(duration_s=20 * loop.config.safety.invalid_cycles_fault * loop.period_s, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD
    assert loop.supervisor.reason.startswith("no valid sensor data from shoulder_back for")


@pytest.mark.parametrize("stop", ["estop", "shutdown"])
def test_the_safe_posture_is_reached_in_hold_ramp_s(direct_data, stop):
    loop, backend = rig(direct_data, **{"safety.hold_ramp_s": 0.8})
    loop.source = lambda x, m: np.where(np.arange(len(x)) % 2, 1.0, -1.0)  # both ends of the range
    loop.run(duration_s=1.0, lockstep=True)
    start = np.abs(loop.watchdog.last)
    assert np.sum(start >= 1.0) >= 5
    setpoints = []
    # On the way the tension rules still come first: the reflex may take a tendon up, and a tendon losing
    # tension is not paid out further; those muscles leave the ramp's check.
    overridden = np.zeros(11, dtype=bool)

    def record(cycle):
        overridden[:] |= loop.watchdog.reflex | loop.watchdog.release_blocked
        setpoints.append(np.where(overridden, 0.0, np.abs(cycle.command.setpoint)))

    if stop == "estop":
        loop.command("estop")
        loop.run(duration_s=1.0, lockstep=True, on_cycle=record)
    else:
        loop.shutdown(lockstep=True, on_cycle=record)
    step = loop.period_s / 0.8
    inside = start <= 1.0  # beyond -1 only the reflex holds a set point, and lets go where it is taut
    for k, setpoint in enumerate(setpoints):  # straight home at the configured speed, never slower
        assert np.all(setpoint[inside] <= np.maximum(start - (k + 1) * step, 0.0)[inside] + 1e-9), k
    home = np.ceil(start / step - 1e-9).astype(int) - 1  # the last cycle of the ramp for each
    for i in np.flatnonzero(inside & (start > 0.5) & ~overridden):
        assert setpoints[home[i]][i] < 1e-9 and setpoints[home[i] - 2][i] > 0.0, i
    assert overridden.sum() <= 4 and np.abs(loop.watchdog.last[inside]).max() < 1e-9  # every one home at the end


def test_a_resumed_run_continues_exactly_like_the_uninterrupted_one(direct_data):
    """Snapshot in the middle of a reflex (a released tendon): the resumed loop, restored from the JSON
    of the snapshot, sends the same commands and trips at the same cycle as the run it was taken from."""
    import json

    def hostile_loop():
        loop, backend = rig(direct_data, **LOOSE)
        real_step = loop.controller.step

        def one_released(x):
            y = real_step(x)
            y[0] = 1.0
            return y

        loop.controller.step = one_released
        return loop, backend

    loop, backend = hostile_loop()
    loop.run(duration_s=1.0, lockstep=True)
    cycle = loop.step()
    while not (loop.watchdog.reflex.any() and loop.watchdog.slack_time.any()):
        cycle = loop.step()
    snapshot = json.loads(json.dumps(loop.snapshot(cycle)))
    resumed, _ = hostile_loop()
    resumed.restore(snapshot)
    for _ in range(300):
        a, b = loop.step(), resumed.step()
        assert a.index == b.index and np.array_equal(a.command.setpoint, b.command.setpoint), a.index
        assert loop.supervisor.state == resumed.supervisor.state
    assert loop.watchdog.state() == resumed.watchdog.state()


def test_an_over_tension_tendon_is_never_shortened_further_on_the_arm(direct_data):
    """Shortening shoulder_back alone by its whole range (12 mm) against the others raises its spring to
    s = 0.29 on this arm: with the level set below that, the block must stop it there. (The shipped
    level, 0.6, is 45 mm of spring: only an outside force, a hand or a load, gets a tendon there.)"""
    level, back = 0.15, 4
    loop, backend = rig(direct_data, **{"safety.over_tension_level": level})
    loop.source = lambda x, m: np.where(np.arange(len(x)) == back, -1.0, 0.0)  # shorten it, hold the rest
    trace = []
    loop.run(duration_s=3.0, lockstep=True,
             on_cycle=lambda c: trace.append((c.measurement.s[back], c.command.setpoint[back])))
    s, setpoint = map(np.array, zip(*trace))
    over = s[1:] > level
    assert over.any() and loop.events.counts["over_tension"] >= 1  # reached
    assert np.all(setpoint[1:][over] >= setpoint[:-1][over])  # and never one step shorter while over
    assert setpoint[-1] > -1.0 and s.max() < 0.25  # stopped near the level, not at the command
