"""The safety state machine alone: every state against every operator action, trips, faults and the
shutdown latch, as docs/safety.md draws them."""

from __future__ import annotations

import logging

import pytest

from myod.events import EventLog, State
from myod.safety.supervisor import ACTIONS, CommandRejected, Supervisor

HOLDING = (State.SAFE_HOLD, State.ESTOP, State.FAULT)


def supervisor_in(state: State, *, trips_enabled: bool = True) -> Supervisor:
    s = Supervisor(EventLog(), trips_enabled=trips_enabled)
    s.start(0.0)
    if state == State.PAUSED:
        s.command("hold", 0.0)
    elif state == State.SAFE_HOLD:
        s.trip("a tendon slack", 0.0)
    elif state == State.ESTOP:
        s.command("estop", 0.0)
    elif state == State.FAULT:
        s.fail("no data", 0.0)
    assert s.state == state
    return s


# (state, action) -> the state after it, or None: refused, nothing changes.
TRANSITIONS = {
    (State.RUNNING, "hold"): State.PAUSED, (State.RUNNING, "resume"): None,
    (State.RUNNING, "clear_fault"): None, (State.RUNNING, "estop"): State.ESTOP,
    (State.PAUSED, "hold"): None, (State.PAUSED, "resume"): State.RUNNING,
    (State.PAUSED, "clear_fault"): None, (State.PAUSED, "estop"): State.ESTOP,
    **{(held, "hold"): None for held in HOLDING},
    **{(held, "resume"): None for held in HOLDING},
    **{(held, "clear_fault"): State.PAUSED for held in HOLDING},
    **{(held, "estop"): State.ESTOP for held in HOLDING},
    **{(state, "reset"): state for state in (State.RUNNING, State.PAUSED, *HOLDING)},
}


@pytest.mark.parametrize("state, action", list(TRANSITIONS))
def test_every_action_in_every_state(state, action):
    s = supervisor_in(state)
    reason = s.reason
    after = TRANSITIONS[(state, action)]
    if after is None:
        with pytest.raises(CommandRejected):
            s.command(action, 1.0)
        assert s.state == state and s.reason == reason  # refused: nothing changed
    else:
        s.command(action, 1.0)
        assert s.state == after
    assert s.controlling == (s.state == State.RUNNING)
    assert s.ramping_home == (s.state in HOLDING)


def test_a_refused_resume_from_a_hold_says_to_clear_it_first():
    with pytest.raises(CommandRejected, match=r"resume: clear_fault first \(state SAFE_HOLD: a tendon slack\)"):
        supervisor_in(State.SAFE_HOLD).command("resume", 1.0)
    with pytest.raises(CommandRejected) as info:
        supervisor_in(State.RUNNING).command("resume", 1.0)
    assert "clear_fault" not in str(info.value)


def test_unknown_actions_are_refused():
    s = supervisor_in(State.RUNNING)
    with pytest.raises(CommandRejected, match="unknown action"):
        s.command("jump", 1.0)
    assert s.state == State.RUNNING and set(ACTIONS) == {"estop", "hold", "resume", "reset", "clear_fault"}


@pytest.mark.parametrize("state", [State.RUNNING, State.PAUSED])
def test_a_trip_holds_from_running_and_paused_and_keeps_its_reason(state):
    s = supervisor_in(state)
    s.trip("3 tendons slack at once", 2.0)
    assert s.state == State.SAFE_HOLD and s.reason == "3 tendons slack at once" and s.ramping_home
    s.trip("something else", 3.0)  # the first reason stays
    assert s.reason == "3 tendons slack at once"


@pytest.mark.parametrize("state", [State.ESTOP, State.FAULT])
def test_a_trip_does_not_weaken_an_estop_or_a_fault(state):
    s = supervisor_in(state)
    s.trip("a tendon slack", 2.0)
    assert s.state == state


def test_with_trips_disabled_only_a_lost_link_is_a_fault():
    s = supervisor_in(State.RUNNING, trips_enabled=False)
    s.trip("a tendon slack", 1.0)
    s.fail("no valid sensor data", 1.0)
    assert s.state == State.RUNNING
    s.fail("the robot link is lost", 2.0, always=True)
    assert s.state == State.FAULT and s.reason == "the robot link is lost"


def test_a_fault_is_entered_from_a_hold_and_never_leaves_an_estop():
    s = supervisor_in(State.SAFE_HOLD)
    s.fail("no data", 1.0)
    assert s.state == State.FAULT
    s = supervisor_in(State.ESTOP)
    s.fail("no data", 1.0)
    assert s.state == State.ESTOP


@pytest.mark.parametrize("state, after", [(State.RUNNING, State.SAFE_HOLD), (State.PAUSED, State.SAFE_HOLD),
                                          (State.SAFE_HOLD, State.SAFE_HOLD), (State.ESTOP, State.ESTOP),
                                          (State.FAULT, State.FAULT)])
def test_shutdown_latches_a_hold_and_keeps_an_estop_or_a_fault(state, after):
    s = supervisor_in(state)
    reason = s.reason
    s.shutdown(5.0)
    assert s.state == after and s.stopping and s.ramping_home and not s.controlling
    assert s.reason == ("shutdown" if state in (State.RUNNING, State.PAUSED) else reason)
    for action in ("clear_fault", "resume", "hold", "reset"):
        with pytest.raises(CommandRejected, match="shutting down"):
            s.command(action, 6.0)
    s.command("estop", 6.0)  # always taken
    assert s.state == State.ESTOP and s.stopping
    s.start(7.0)
    assert s.state == State.ESTOP


def test_start_only_leaves_init():
    s = Supervisor(EventLog())
    assert s.state == State.INIT and not s.controlling and not s.ramping_home
    s.start(0.0)
    assert s.state == State.RUNNING
    s.command("hold", 0.1)
    s.start(0.2)
    assert s.state == State.PAUSED
    late = Supervisor(EventLog())
    late.shutdown(0.0)  # stopped before the first cycle: never runs
    late.start(0.1)
    assert late.state == State.SAFE_HOLD and not late.controlling


def test_every_transition_is_an_event_with_its_time_and_level():
    events = EventLog()
    s = Supervisor(events)
    s.start(0.5)
    s.trip("a tendon slack", 1.5)
    s.command("estop", 2.5)
    s.command("clear_fault", 3.5)
    got = [(e.time, e.kind, e.message, e.level) for e in events.recent]
    assert got == [(0.5, "state", "INIT -> RUNNING: started", logging.INFO),
                   (1.5, "state", "RUNNING -> SAFE_HOLD: a tendon slack", logging.ERROR),
                   (2.5, "state", "SAFE_HOLD -> ESTOP: operator E-stop", logging.WARNING),
                   (3.5, "state", "ESTOP -> PAUSED: operator cleared: operator E-stop", logging.INFO)]
    s.command("resume", 4.0)
    s.command("hold", 4.1)
    s.shutdown(4.2)
    assert [(e.time, e.message) for e in list(events.recent)[-3:]] == [
        (4.0, "PAUSED -> RUNNING: operator resume"), (4.1, "RUNNING -> PAUSED: operator hold"),
        (4.2, "PAUSED -> SAFE_HOLD: shutdown")]
    s.fail("no data", 4.5)
    assert events.recent[-1].level == logging.ERROR and events.recent[-1].time == 4.5


def test_operator_transitions_name_the_operator():
    s = supervisor_in(State.RUNNING)
    s.command("hold", 1.0)
    assert s.reason == "operator hold"
    s.command("resume", 2.0)
    assert s.reason == "operator resume"
    s.command("estop", 3.0)
    assert s.reason == "operator E-stop"


def test_a_lost_link_is_named_as_the_cause_of_a_fault_already_entered():
    """No data for long (FAULT), then the link is found lost: the summary must say why."""
    s = supervisor_in(State.FAULT)
    s.fail("no valid sensor data from any muscle for 100 cycles", 1.0)
    assert s.reason == "no data"
    s.fail("robot link lost: connection reset", 2.0, always=True)
    assert s.state == State.FAULT and s.reason == "robot link lost: connection reset"
    assert (s.events.recent[-1].time, s.events.recent[-1].level) == (2.0, logging.ERROR)
    s.fail("robot link lost: connection reset", 3.0, always=True)
    assert s.events.counts["state"] == 3  # (start, fault, cause) and not once more
    e = supervisor_in(State.ESTOP)
    e.fail("robot link lost", 2.0, always=True)
    assert e.state == State.ESTOP and e.reason == "operator E-stop"


def test_a_fresh_supervisor_is_in_init_with_an_empty_reason_and_not_stopping():
    """What ``myod status`` shows before the first cycle: a string reason (JSON ""), not null."""
    s = Supervisor(EventLog())
    assert (s.state, s.reason, s.stopping, s.controlling, s.ramping_home) == (State.INIT, "", False, False, False)

