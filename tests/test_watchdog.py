"""The tension watchdog alone, on synthetic measurements whose answer is known: each promise of
docs/safety.md as a user relies on it (what the tendon is told), cycle by cycle.

The motor is taken to follow its set point exactly (l = the last command), so every difference between
what the controller asked for and what went out is the watchdog's doing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import make_config
from myod.backend import Measurement
from myod.events import EventLog
from myod.safety.watchdog import Watchdog

N = 11


@pytest.fixture
def config(direct_data):
    return make_config(direct_data)


def watchdog_for(config):
    return Watchdog(config, EventLog())


def measured(watchdog, s, *, l=None, valid=None, time=0.0) -> Measurement:
    """Tension s per muscle (scalar or array); l defaults to the last command (the motor followed)."""
    s = np.broadcast_to(np.asarray(s, float), (N,)).copy()
    l = watchdog.last if l is None else np.asarray(l, float)
    valid = np.ones(N, dtype=bool) if valid is None else valid
    return Measurement(time, l, s, l + s, valid)


def run(watchdog, target, s, cycles, t0=0.0):
    """``cycles`` cycles at constant target and tension; the commands and every cycle's trips."""
    commands, trips = [], []
    for k in range(cycles):
        command, tripped = watchdog.filter(np.broadcast_to(target, (N,)).astype(float),
                                           measured(watchdog, s, time=t0 + k * watchdog.dt))
        commands.append(command.setpoint)
        trips.append(tripped)
    return np.array(commands), trips


def test_set_points_never_move_faster_than_the_rate_limit(config):
    watchdog = watchdog_for(config)
    step = config.safety.setpoint_rate_per_s * config.period_s
    rng = np.random.default_rng(1)
    previous = watchdog.last
    for _ in range(300):  # a wild controller, taut tendons
        command, trips = watchdog.filter(rng.uniform(-3, 3, N), measured(watchdog, 0.0))
        assert np.abs(command.setpoint - previous).max() <= step * (1 + 1e-9)
        assert trips == []
        previous = command.setpoint
    # ... and it does get where it is told, at exactly that speed.
    commands, _ = run(watchdog_for(config), 1.0, 0.0, 10)
    assert np.allclose(commands[:, 0], np.minimum(1.0, step * np.arange(1, 11)))


def test_an_over_tension_tendon_is_never_shortened_further(config):
    watchdog = watchdog_for(config)
    level = config.safety.over_tension_level
    s = np.zeros(N)
    s[0] = level + 0.05  # shoulder_front pulled hard, e.g. by a hand on the arm
    commands, _ = run(watchdog, -1.0, s, 50)  # the controller shortens everything
    assert np.all(commands[:, 0] == 0.0)  # not one step shorter
    assert commands[-1, 1:].max() == -1.0  # the others are shortened
    assert watchdog.events.counts.get("over_tension") == 1
    paid_out, _ = run(watchdog, 1.0, s, 5)  # paying out is always allowed
    assert np.all(np.diff(np.r_[0.0, paid_out[:, 0]]) > 0)
    s[0] = level - 0.05  # below the level again: shortening goes on
    again, _ = run(watchdog, -1.0, s, 5)
    assert again[-1, 0] < paid_out[-1, 0]


def test_over_tension_stops_the_motor_where_it_is_not_where_it_was_told_to_go(config):
    watchdog = watchdog_for(config)
    run(watchdog, -1.0, 0.0, 10)  # set points at -1 already ...
    s = np.zeros(N)
    s[0] = config.safety.over_tension_level + 0.05
    command, _ = watchdog.filter(np.full(N, -1.0), measured(watchdog, s, l=np.full(N, -0.4)))  # ... motors at -0.4
    assert command.setpoint[0] == -0.4  # held where the motor is: it shortens no further
    assert command.setpoint[1] == -1.0  # the others go on


def test_a_slack_tendon_gets_the_reflex_then_trips_after_slack_fault_s(config):
    safety, alpha = config.safety, config.sensors.alpha
    watchdog = watchdog_for(config)
    s = np.zeros(N)
    s[0] = -alpha  # no tension at all, whatever the motor does
    commands, trips = run(watchdog, 0.0, s, int(1.5 * safety.slack_fault_s / config.period_s))
    # The reflex shortens at its rate, after the debounce, down to its floor below l = -1.
    reflex_step = safety.reflex_rate_per_s * config.period_s
    debounce = int(np.ceil(safety.slack_debounce_s / config.period_s))
    assert np.all(commands[:debounce - 1, 0] == 0.0)
    assert np.diff(commands[debounce + 1:debounce + 20, 0]) == pytest.approx(-reflex_step)
    assert commands[-1, 0] == pytest.approx(-1.0 - safety.reflex_reach)
    assert np.all(commands[:, 1:] == 0.0)  # the others are not touched
    # One tendon slack for slack_fault_s despite the reflex trips SAFE_HOLD, naming it; not earlier.
    first = next(k for k, t in enumerate(trips) if t)
    assert first == pytest.approx(safety.slack_fault_s / config.period_s, abs=1.5)
    assert trips[first] == [f"shoulder_front slack for {safety.slack_fault_s:g} s despite the reflex"]
    assert all(trips[k] for k in range(first, len(trips)))  # and keeps saying so


@pytest.mark.parametrize("reading", ["stale", "missing"])
def test_a_reflex_whose_reading_goes_bad_holds_the_tendon_neither_pulled_blind_nor_let_go(config, reading):
    """A silent board's last reading (stale) or none at all (NaN): the reflex's shortening needs a reading
    to stop at, so without one the tendon is held where its set point is, whatever the target (the
    controller or the ramp home would pay it out); with a valid reading again, the reflex goes on."""
    alpha = config.sensors.alpha
    watchdog = watchdog_for(config)
    s = np.zeros(N)
    s[0] = -alpha
    run(watchdog, 0.0, s, int(2 * config.safety.slack_debounce_s / config.period_s) + 5)
    assert watchdog.reflex[0]
    held = watchdog.last[0]
    bad = np.ones(N, dtype=bool)
    bad[0] = False
    l, s_bad = watchdog.last, s.copy()
    if reading == "missing":
        l[0], s_bad[0] = np.nan, np.nan
    for k in range(50):  # half a second: longer than SAFE_HOLD takes to come, the watchdog's own rule
        command, _ = watchdog.filter(np.full(N, 0.5), Measurement(1.0 + k * watchdog.dt, l, s_bad, l + s_bad, bad))
        assert command.setpoint[0] == held, k  # not shortened further, not paid out toward the target
        assert np.all(np.isfinite(command.setpoint))
    assert command.setpoint[1] > 0.0  # the others follow their target as before
    commands, _ = run(watchdog, 0.5, s, 5, t0=2.0)  # its reading is back, still slack: the reflex again
    assert np.all(np.diff(np.concatenate([[held], commands[:, 0]])) < 0)


def test_several_slack_tendons_at_once_trip_after_their_debounce(config):
    safety, alpha = config.safety, config.sensors.alpha
    count, lasting = safety.slack_muscles_fault, safety.slack_muscles_fault_s
    s = np.zeros(N)
    s[:count - 1] = -alpha  # one fewer than the limit: reflexes, no trip (until slack_fault_s)
    _, trips = run(watchdog_for(config), 0.0, s, int(1.0 / config.period_s))
    assert not any(trips)
    s[:count] = -alpha
    _, trips = run(watchdog_for(config), 0.0, s, int(1.0 / config.period_s))
    first = next(k for k, t in enumerate(trips) if t)
    assert first == pytest.approx(lasting / config.period_s, abs=1.5)
    assert trips[first][0].startswith(f"{count} tendons slack at once: shoulder_front")


def test_a_tendon_losing_tension_is_never_paid_out_further(config):
    safety, alpha = config.safety, config.sensors.alpha
    watchdog = watchdog_for(config)
    release = alpha * (2 * safety.slack_tension_fraction - 1)  # below this: losing tension
    s = np.zeros(N)
    s[0] = release - 0.01  # taut, but not by much
    commands, trips = run(watchdog, 1.0, s, 30)  # the controller pays everything out
    assert np.all(commands[:, 0] == 0.0) and commands[-1, 1] == 1.0
    assert not any(trips) and watchdog.reflex_count == 0  # not slack: no reflex
    # Hysteresis: just above the level it stays blocked; well above it, it may pay out again.
    s[0] = release + 0.05 * alpha
    commands, _ = run(watchdog, 1.0, s, 3)
    assert np.all(commands[:, 0] == 0.0)
    s[0] = release + 0.2 * alpha
    commands, _ = run(watchdog, 1.0, s, 3)
    assert commands[-1, 0] > 0.0


def test_invalid_readings_neither_start_nor_stop_a_reflex(config):
    alpha = config.sensors.alpha
    watchdog = watchdog_for(config)
    s = np.full(N, -alpha)
    valid = np.zeros(N, dtype=bool)  # nothing trustworthy: no reflex on garbage
    for k in range(20):
        watchdog.filter(np.zeros(N), measured(watchdog, s, valid=valid, time=k * 0.01))
    assert watchdog.reflex_count == 0 and not watchdog.slack_time.any()


def test_restored_state_continues_exactly_like_the_uninterrupted_watchdog(config):
    """What ``myod run --resume`` relies on: slack timers, reflexes and the blocks carry over."""
    alpha = config.sensors.alpha
    release = alpha * (2 * config.safety.slack_tension_fraction - 1)
    s = np.zeros(N)
    s[0] = -alpha  # mid-reflex, its slack timer running
    s[1] = release + 0.05 * alpha  # inside the low-tension hysteresis band (blocked only if it was)
    s[2] = config.safety.over_tension_level + 0.1
    s_before = s.copy()
    s_before[1] = release - 0.01
    target = np.r_[0.0, 1.0, -1.0, np.full(N - 3, 0.5)]

    uninterrupted = watchdog_for(config)
    run(uninterrupted, target, s_before, 150)
    saved = json.loads(json.dumps(uninterrupted.state()))  # as a snapshot file carries it
    resumed = watchdog_for(config)
    resumed.restore(saved)
    expected, expected_trips = run(uninterrupted, target, s, 250, t0=1.5)
    got, got_trips = run(resumed, target, s, 250, t0=1.5)
    assert np.array_equal(got, expected) and got_trips == expected_trips
    assert any(expected_trips)  # the slack timer carried over: the trip comes at the same cycle
    assert resumed.reflex_count == uninterrupted.reflex_count
    assert "over_tension" not in resumed.events.counts  # already known before the snapshot: not news


def test_a_disconnected_muscle_is_always_held_at_zero(direct_data):
    config = make_config(direct_data, **{"muscles": [dict(m, connected=(i != 2)) for i, m in
                                                     enumerate(direct_data["muscles"])]})
    watchdog = watchdog_for(config)
    for target in (1.0, -1.0, 5.0, -5.0):
        commands, _ = run(watchdog, target, 0.0, 20)
        assert np.all(commands[:, 2] == 0.0) and commands[-1, 0] == float(np.clip(target, -1, 1))


def test_with_safety_off_the_range_clamp_remains(direct_data):
    """``safety.enabled: false`` (tests only) drops reflexes, blocks, rate limit and trips, never the
    calibrated range [-1, 1]."""
    config = make_config(direct_data, **{"safety.enabled": False})
    watchdog, alpha = watchdog_for(config), config.sensors.alpha
    for target, expected in ((-5.0, -1.0), (5.0, 1.0), (0.25, 0.25), (-0.75, -0.75)):
        command, trips = watchdog.filter(np.full(N, target), measured(watchdog, -alpha))  # slack everywhere
        assert np.all(command.setpoint == expected) and trips == []


def test_levels_are_strict_and_every_reflex_and_slack_cycle_is_counted(config):
    """Slack means below the level, taut again means above the release level (docs/safety.md); the
    counts ``myod status`` shows are exact."""
    watchdog = watchdog_for(config)
    s = np.zeros(N)
    s[0] = watchdog.slack_level  # at the level: not slack
    run(watchdog, 0.0, s, 50)
    assert watchdog.reflex_count == 0 and watchdog.slack_cycles == 0
    s[0] = watchdog.slack_level - 1e-6  # just below it
    run(watchdog, 0.0, s, 40)
    assert watchdog.reflex_count == 1 and watchdog.slack_cycles == 40
    s[0] = watchdog.release_level  # at the release level: the reflex goes on shortening
    before = watchdog.last[0]
    commands, _ = run(watchdog, 0.0, s, 3)
    assert watchdog.reflex[0] and commands[-1, 0] < before
    assert watchdog.slack_cycles == 40  # not slack any more, though
    s[0] = watchdog.release_level + 1e-6  # above it: released
    run(watchdog, 0.0, s, 1)
    assert not watchdog.reflex[0] and watchdog.events.counts["reflex_end"] == 1
    s[0] = -config.sensors.alpha  # a second episode, a second reflex
    run(watchdog, 0.0, s, 10)
    assert watchdog.reflex_count == 2 and watchdog.slack_cycles == 50


def test_several_slack_tendons_trip_on_the_cycle_their_debounce_is_reached(direct_data):
    """At 64 Hz the debounce of 0.25 s is exactly 16 cycles: the trip comes on the 16th slack cycle."""
    config = make_config(direct_data, rate_hz=64, **{"safety.slack_muscles_fault_s": 0.25})
    s = np.zeros(N)
    s[:config.safety.slack_muscles_fault] = -config.sensors.alpha
    _, trips = run(watchdog_for(config), 0.0, s, 20)
    assert [bool(t) for t in trips] == [False] * 15 + [True] * 5


def test_an_over_tension_hold_never_commands_beyond_the_range(config):
    """The motor measured beyond l = 1 (pushed there) under over-tension: held, but within the range."""
    watchdog = watchdog_for(config)
    run(watchdog, 1.0, 0.0, 60)  # paid out to the end of the range
    s = np.zeros(N)
    s[0] = config.safety.over_tension_level + 0.05
    command, _ = watchdog.filter(np.full(N, -1.0), measured(watchdog, s, l=np.full(N, 1.3)))
    assert command.setpoint[0] == 1.0


def test_the_low_tension_and_over_tension_levels_are_strict_and_each_block_is_one_event(config):
    watchdog = watchdog_for(config)
    s = np.zeros(N)
    s[0] = watchdog.release_level - 1e-6  # losing tension: blocked, one event however long
    commands, _ = run(watchdog, 1.0, s, 10)
    assert np.all(commands[:, 0] == 0.0) and watchdog.events.counts["release_blocked"] == 1
    s[0] = watchdog.release_level + 0.1 * config.sensors.alpha  # the top of the hysteresis band: released
    commands, _ = run(watchdog, 1.0, s, 3)
    assert commands[-1, 0] > 0.0
    s[0] = config.safety.over_tension_level  # at the over-tension level: not over it, shortening allowed
    commands, _ = run(watchdog, -1.0, s, 3)
    assert np.all(np.diff(commands[:, 0]) < 0) and "over_tension" not in watchdog.events.counts


def test_one_slack_tendon_trips_on_the_cycle_slack_fault_s_is_reached(direct_data):
    """At 64 Hz, slack_fault_s = 0.5 s is exactly 32 cycles: the trip comes on the 32nd slack cycle."""
    config = make_config(direct_data, rate_hz=64, **{"safety.slack_fault_s": 0.5})
    s = np.zeros(N)
    s[0] = -config.sensors.alpha
    _, trips = run(watchdog_for(config), 0.0, s, 34)
    assert [bool(t) for t in trips] == [False] * 31 + [True] * 3


def test_a_slack_fraction_above_one_half_releases_at_pretension(direct_data):
    """The release level is twice the slack fraction, but never above pretension (s = 0): with a
    fraction of 0.6 a tendon just above pretension is taut and may be paid out."""
    config = make_config(direct_data, **{"safety.slack_tension_fraction": 0.6})
    s = np.zeros(N)
    s[0] = 0.05 * config.sensors.alpha
    commands, _ = run(watchdog_for(config), 1.0, s, 3)
    assert commands[-1, 0] > 0.0
