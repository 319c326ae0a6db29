"""The fault-injection matrix: for each fault the reaction, the event, and no dislocation with the
watchdog on; and proof that the hostile sequence does dislocate the shoulder with the watchdog off."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from conftest import make_config
from myod.backend import create_backend
from myod.events import State
from myod.loop import ControlLoop
from myod.supervisor import CommandRejected


def rig(data, **changes):
    config = make_config(data, **changes)
    backend = create_backend(config)
    return ControlLoop(config, backend), backend


def release_everything(loop):
    """A hostile controller: every motor pays out its tendon as far as it may, always."""
    loop.controller.step = lambda x: np.ones(len(x))


def dislocations(backend) -> int:
    return backend.ground_truth()["dislocations"]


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
    springs = []
    loop.run(duration_s=5.0, lockstep=True, on_cycle=lambda c: springs.append(backend.arm.spring_elongation()))
    assert dislocations(backend) == 0
    assert {"shoulder_front", "shoulder_back", "shoulder_lat", "shoulder_med"} <= blocked
    assert np.min(springs) > 0.0  # no tendon ever went slack: paying out stopped in time


def test_persistent_slack_trips_safe_hold(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    loop.run(duration_s=0.5, lockstep=True)
    # Three motors around the shoulder (front, lateral, back) run out to their end of travel whatever
    # they are told (behind the watchdog's back): their tendons stay slack despite the reflex, and it
    # must notice them slack at once.
    command, broken = backend.arm.command, np.isin(np.arange(11), [0, 2, 4])
    backend.arm.command = lambda target: command(np.where(broken, np.inf, target))
    loop.run(duration_s=1.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "slack at once" in loop.supervisor.reason
    assert loop.events.counts["reflex"] >= 3 and dislocations(backend) == 0
    with pytest.raises(CommandRejected, match="clear_fault first"):
        loop.command("resume")


def test_a_single_slack_tendon_gets_the_reflex_and_the_run_goes_on(direct_data):
    loop, backend = rig(direct_data, **LOOSE)
    real_step = loop.controller.step

    def one_hostile(x):
        y = real_step(x)
        y[0] = 1.0  # shoulder_front always released
        return y

    loop.controller.step = one_hostile
    reflexes = []
    loop.events.listeners.append(lambda e: reflexes.append(e) if e.kind == "reflex" else None)
    loop.run(duration_s=5.0, lockstep=True)
    assert reflexes and reflexes[0].muscle == "shoulder_front"
    assert dislocations(backend) == 0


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
    assert loop.stats.invalid_cycles >= 10 and dislocations(backend) == 0
    backend.read = read
    assert loop.command("clear_fault").startswith("cleared") and loop.command("resume") == "running"
    assert loop.step().y is not None


def test_loop_stall_trips_safe_hold(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=1.0, on_cycle=lambda c: time.sleep(0.03) if c.index > 5 else None)
    assert loop.stats.overruns >= 20
    assert loop.supervisor.state == State.SAFE_HOLD and "overruns" in loop.supervisor.reason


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
    assert dislocations(backend) == 0


def test_board_reboot_trips_safe_hold_naming_the_board(can_rig):
    loop, backend, emulator = can_rig
    emulator.reboot(1)
    loop.run(duration_s=2.0, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD
    assert "board 1 rebooted" in loop.supervisor.reason and loop.events.counts["backend"] >= 1
    assert dislocations(backend) == 0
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
    assert loop.supervisor.state == State.RUNNING and dislocations(backend) == 0


def test_bus_off_trips_safe_hold(can_rig):
    loop, backend, emulator = can_rig
    emulator.bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    loop.run(duration_s=1.5, lockstep=True)
    assert loop.supervisor.state == State.SAFE_HOLD and "bus-off" in loop.supervisor.reason
    assert dislocations(backend) == 0


def test_estop_reaches_the_boards(can_rig):
    loop, backend, emulator = can_rig
    loop.command("estop")
    loop.run(duration_s=1.5, lockstep=True)
    assert all(b.latched for b in emulator.boards) and loop.supervisor.state == State.ESTOP
    assert np.all(emulator.arm.spring_elongation() > 0.004) and dislocations(backend) == 0
    loop.command("clear_fault")
    loop.run(duration_s=0.3, lockstep=True)
    assert backend.faults() == [] and not any(b.latched for b in emulator.boards)


def test_ten_minutes_of_the_free_arm_without_a_dislocation(direct_data):
    loop, backend = rig(direct_data)
    loop.run(duration_s=600.0, lockstep=True)
    assert loop.supervisor.state == State.RUNNING, loop.supervisor.reason
    assert dislocations(backend) == 0
    assert loop.stats.slack_fraction < 0.05


def test_only_the_reflex_may_shorten_beyond_the_controllers_range(direct_data):
    """The controller's set points stay in [-1, 1]; a slack tendon at l = -1 is still taken up, down to
    -1 - safety.reflex_reach (the motor's travel beyond the calibrated range is there for that)."""
    from myod.backend import Measurement
    from myod.watchdog import Watchdog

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
