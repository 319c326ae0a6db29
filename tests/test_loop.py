"""The control loop on the real virtual arm: determinism, moving from C = 0, rate keeping, command limits."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import make_config
from myod.registry import create_backend
from myod.control.loop import ControlLoop, LoopStats


def lockstep(config, seconds, observe=None):
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    loop.run(duration_s=seconds, lockstep=True, on_cycle=observe)
    return loop, backend


def trajectory(config, seconds):
    xs = []
    loop, _ = lockstep(config, seconds, lambda c: xs.append(c.measurement.x.copy()))
    return np.array(xs), loop.controller.C.copy()


def test_lockstep_is_bit_for_bit_deterministic(direct_data):
    config = make_config(direct_data)
    xs_a, C_a = trajectory(config, 5.0)
    xs_b, C_b = trajectory(config, 5.0)
    assert xs_a.tobytes() == xs_b.tobytes() and C_a.tobytes() == C_b.tobytes()
    xs_c, _ = trajectory(make_config(direct_data, seed=1), 5.0)
    assert not np.array_equal(xs_a, xs_c)  # the seed matters


def tip_std_per_window(config, seconds, window_s=10.0):
    """Standard deviation of the tip position (norm over x, y, z) in consecutive windows."""
    tips = []

    def observe(cycle):
        if cycle.index % 5 == 0:
            tips.append(backend_ref[0].ground_truth()["tip_position_m"])

    backend_ref = []
    backend = create_backend(config)
    backend_ref.append(backend)
    ControlLoop(config, backend).run(duration_s=seconds, lockstep=True, on_cycle=observe)
    per_window = int(window_s * config.rate_hz / 5)
    tips = np.array(tips)
    return [float(np.linalg.norm(tips[i:i + per_window].std(axis=0))) for i in range(0, len(tips), per_window)]


def test_arm_starts_moving_from_C_zero_and_keeps_moving(direct_data):
    """The whole point of DEP: at the default kappa the free arm moves by itself, within 10 s, for good."""
    stds = tip_std_per_window(make_config(direct_data), 40.0)
    assert all(s > 0.02 for s in stds), stds  # > 2 cm of tip motion in every 10 s window


def test_below_critical_kappa_the_arm_stays_still(direct_data):
    """The check above can fail: with a tiny loop gain the same arm settles and stays."""
    stds = tip_std_per_window(make_config(direct_data, **{"dep.kappa": 0.05}), 30.0)
    assert all(s < 0.005 for s in stds[1:]), stds


def test_papers_configuration_with_two_shoulder_muscles_disconnected_moves(direct_data):
    for muscle in direct_data["muscles"]:
        if muscle["name"] in ("shoulder_lat", "shoulder_med"):
            muscle["connected"] = False
    config = make_config(direct_data)
    loop, backend = lockstep(config, 1.0)
    assert loop.controller.n_sensors == 9
    stds = tip_std_per_window(config, 30.0)
    assert all(s > 0.01 for s in stds), stds  # it moves less than the full arm, but never stops


def test_commands_stay_in_calibrated_range_whatever_the_controller_says(direct_data):
    config = make_config(direct_data)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    hostile = iter([np.full(11, 7.0), np.full(11, -7.0), np.full(11, np.nan)] * 100)
    loop.controller.step = lambda x: next(hostile)  # the watchdog is the only path to the motors
    commands = []
    loop.run(duration_s=3.0, lockstep=True, on_cycle=lambda c: commands.append(c.command.setpoint))
    commands = np.array(commands)
    assert np.all(np.isfinite(commands)) and np.all(np.abs(commands) <= 1.0)
    motor, cal = backend.arm.data.act - backend.setup.home_m, backend.calibration
    assert np.all(motor >= cal.length_min_m - 1e-12) and np.all(motor <= cal.length_max_m + 1e-12)


@pytest.mark.realtime
def test_real_time_loop_keeps_its_rate_and_counts_overruns(direct_data):
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    stats = loop.run(duration_s=0.5)
    assert stats.steps == 50 and stats.wall_s >= 0.49  # paced by the clock, not as fast as possible
    slow = ControlLoop(config, create_backend(config))
    stats = slow.run(duration_s=0.2, on_cycle=lambda c: time.sleep(0.025) if c.index % 2 == 0 else None)
    assert stats.overruns >= 5  # every slow cycle misses its deadline and is counted
    if stats.overruns < config.safety.overruns_fault:  # (a loaded machine may add some of its own)
        assert slow.supervisor.state.value == "RUNNING"  # fewer than overruns_fault within 1 s: no trip


@pytest.mark.realtime
def test_a_stalled_cycle_is_logged_with_how_late_it_was(direct_data, caplog):
    """Boards and guards time out on a silent host: the operator should see the stall that caused it."""
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    with caplog.at_level("WARNING", logger="myod.control.loop"):
        loop.run(duration_s=0.1, on_cycle=lambda c: time.sleep(0.12) if c.index == 4 else None)
    stalls = [r.getMessage() for r in caplog.records if "the loop stalled" in r.getMessage()]
    assert len(stalls) >= 1 and stalls[0].startswith("cycle 5 ended "), stalls
    assert int(stalls[0].split()[3]) >= 100  # ms late, at least the sleep beyond the period


def test_invalid_sensors_hold_the_last_command(direct_data):
    config = make_config(direct_data)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    loop.run(duration_s=1.0, lockstep=True)
    assert loop.step().controlling is True  # the record says the controller drives (snapshots follow it)
    read = backend.read
    C = loop.controller.C.copy()

    def broken():
        m = read()
        m.x[3] = np.nan
        return m

    backend.read = broken
    last = loop.watchdog.last
    cycle = loop.step()
    assert cycle.y is None and np.array_equal(cycle.command.setpoint, last)
    assert loop.stats.invalid_cycles == 1 and np.array_equal(loop.controller.C, C)
    loop.command("hold")
    backend.read = read
    assert loop.step().controlling is False and loop.supervisor.state.value == "PAUSED"


def test_lockstep_refused_for_backends_that_cannot(direct_data):
    config = make_config(direct_data)
    backend = create_backend(config)
    backend.supports_lockstep = False
    with pytest.raises(RuntimeError, match="lockstep"):
        ControlLoop(config, backend).run(duration_s=1.0, lockstep=True)


@pytest.mark.realtime
def test_shutdown_in_real_time_takes_the_ramp_s_time_on_the_clock(direct_data):
    """Without lockstep the ramp home is paced by the clock (a load can only make it slower)."""
    config = make_config(direct_data, **{"safety.hold_ramp_s": 0.3})
    loop = ControlLoop(config, create_backend(config))
    loop.run(duration_s=0.2, lockstep=True)
    start = time.monotonic()
    loop.shutdown()
    assert time.monotonic() - start >= 0.3 + 0.2 - 0.02 and loop.supervisor.stopping


@pytest.mark.parametrize("robot", [True, False])
def test_a_resume_restores_the_robot_only_when_asked(direct_data, robot):
    """On the real robot no snapshot can set the physical state: ``robot=False`` leaves it alone."""
    config = make_config(direct_data)
    loop, backend = lockstep(config, 1.0)
    snapshot = loop.snapshot(loop.step())
    other = ControlLoop(config, create_backend(config))
    other.run(duration_s=0.3, lockstep=True)
    before = other.backend.snapshot()
    other.restore(snapshot, robot=robot)
    assert (other.backend.snapshot() == snapshot["robot"]) is robot
    assert (other.backend.snapshot() == before) is not robot
    assert other.controller.state() == snapshot["controller"] and other.first_index == snapshot["cycle"] + 1
    nothing = dict(snapshot, robot=None)  # a snapshot taken without the robot's state: controller only
    third = ControlLoop(config, create_backend(config))
    third.restore(nothing)
    assert third.controller.state() == snapshot["controller"]


def test_every_observer_is_stopped_even_when_one_fails(direct_data):
    """A Zenoh session that will not close must not leave the recording open: each observer's stop runs,
    then the first failure is raised."""
    from myod.control.observer import Observer

    class Failing(Observer):
        def stop(self) -> None:
            raise RuntimeError("will not close")

    class Counting(Observer):
        stopped = 0
        events = 0

        def on_event(self, event) -> None:  # noqa: ANN001
            self.events += 1

        def stop(self) -> None:
            self.stopped += 1

    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    counting = Counting()
    loop.add_observer(Failing())
    loop.add_observer(counting)
    loop.run(duration_s=0.1, lockstep=True)
    assert counting.events >= 1  # the start's state event reached it
    with pytest.raises(RuntimeError, match="will not close"):
        loop.stop_observers()
    assert counting.stopped == 1 and loop.observers == [] and loop.events.listeners == []
    loop.backend.close()


def test_the_motion_amplitude_is_the_standard_deviation_of_x_averaged_over_muscles():
    """Known answers on synthetic x: a still muscle 0, a sine of amplitude A gives A / sqrt(2), noise of
    standard deviation sigma gives sigma, whatever their offsets; the summary averages over muscles (what
    the MyoMuscle arm's sweep reads to tell a moving arm from one that stands still)."""
    stats, rng = LoopStats(), np.random.default_rng(0)
    t = np.arange(20000) * 0.01
    for k in range(len(t)):
        stats.add(np.array([0.3, 0.2 + 0.5 * np.sin(2 * np.pi * 0.7 * t[k]), -0.1 + 0.2 * rng.normal()]), False)
    parts = [0.0, 0.5 / np.sqrt(2), 0.2]
    assert stats.motion_amplitude == pytest.approx(np.mean(parts), rel=0.01)
    assert LoopStats().motion_amplitude == 0.0
