"""The telemetry thread (``myod.interfaces.telemetry``): it says exactly what the loop's thread would have
said, it never holds the loop up (a stuck observer costs dropped cycles, counted, never a late cycle), and a
failing observer silences only itself. The loop's own timing is measured on its clock."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from conftest import CHANGING_SCENARIOS, VirtualClock, make_config, recorded_lockstep, wait_for, with_changing_scenario
from myod.control.loop import ControlLoop
from myod.control.observer import Observer
from myod.events import Event
from myod.interfaces.messages import MessageBuilder
from myod.interfaces.telemetry import SWITCH_INTERVAL_S, Telemetry
from myod.registry import create_backend


@pytest.mark.parametrize("scenario", [None, *CHANGING_SCENARIOS])
def test_the_telemetry_thread_records_what_the_loops_thread_would(tmp_path, direct_data, scenario):
    """Every message built on the other thread from the copies taken at hand-off (C, the simulator's
    state, the snapshot) equals the one built live, cycle for cycle: ground truth (a string shortened,
    a hand that grabs and lets go), controller, snapshot, events in their place."""
    config = with_changing_scenario(tmp_path, make_config(direct_data, seed=3), scenario)
    live = recorded_lockstep(tmp_path, config, "live.mcap", threaded=False)
    handed = recorded_lockstep(tmp_path, config, "handed.mcap", threaded=True)
    assert len(live) == len(handed)
    for topic in {topic for topic, _, _ in live}:
        assert [m for t, _, m in handed if t == topic] == [m for t, _, m in live if t == topic], topic
    topics = {topic.split("/")[-1] for topic, _, _ in live}
    assert {"state", "ground_truth", "controller", "snapshot", "events"} <= topics
    truths = [m for t, _, m in handed if t.endswith("/ground_truth")]
    assert len(truths) == 350 and len({tuple(m["tip_position_m"]) for m in truths}) > 300  # the arm moved
    if scenario == "pendulum":
        assert truths[0]["string_length_m"] > truths[200]["string_length_m"] == pytest.approx(0.2)
    if scenario == "handshake":
        assert [m["hand_holding"] for m in truths[::50]] == [False, False, True, True, True, False, False]


def test_scenes_built_on_the_telemetry_thread_are_the_live_ones(direct_data):
    """The 3D scene (links and tendon paths) read from the hand-off copy, against the arm read live."""
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    loop.run(duration_s=1.0, lockstep=True)
    observed = loop.backend.observe()
    live = loop.backend.scene()
    loop.run(duration_s=0.5, lockstep=True)  # the arm moves on; the copy must not
    later = loop.backend.scene()
    copied = observed.scene()
    assert copied.time == live.time != later.time
    for (name, (p, q)), (_, (p_live, q_live)) in zip(copied.bodies.items(), live.bodies.items()):
        assert np.array_equal(p, p_live) and np.array_equal(q, q_live), name
    assert all(np.array_equal(a, b) for a, b in zip(copied.tendons, live.tendons))
    assert observed.ground_truth()["qpos"] != loop.backend.ground_truth()["qpos"]
    observed.release()
    loop.backend.close()


class _Stuck(Observer):
    """An observer that hangs in on_cycle (a Zenoh session that never returns, a dead disk) until let go."""

    def __init__(self) -> None:
        self.release, self.inside = threading.Event(), threading.Event()
        self.cycles: list[int] = []
        self.events: list[str] = []

    def on_cycle(self, cycle) -> None:
        self.cycles.append(cycle.index)
        self.inside.set()
        assert self.release.wait(120), "never let go"

    def on_event(self, event: Event) -> None:
        self.events.append(event.kind)


def test_a_stuck_observer_costs_dropped_cycles_never_the_loop(direct_data):
    """... and the short thread-switch interval holds only while the telemetry thread has work."""
    python_s = sys.getswitchinterval()
    config = make_config(direct_data)
    clock = VirtualClock()
    loop = ControlLoop(config, create_backend(config), clock=clock, sleep=clock.sleep)
    telemetry = Telemetry(loop, MessageBuilder(loop), capacity_s=0.05)  # 5 cycles may wait
    stuck = _Stuck()
    telemetry.add(stuck)
    loop.add_observer(telemetry)
    try:
        loop.run(duration_s=0.1)
        assert stuck.inside.wait(30)
        loop.apply_params({"kappa": 0.45})  # an event while it hangs
        stats = loop.run(duration_s=2.0)  # real time on the loop's clock
        assert not stuck.release.is_set() and stuck.cycles == [0]  # the loop ran on while it hung
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)  # busy: the loop gets the GIL back soon
        stuck.release.set()
        assert wait_for(lambda: telemetry.waiting == 0 and sys.getswitchinterval() == python_s)  # idle: Python's
    finally:
        stuck.release.set()
        loop.stop_observers()
        loop.backend.close()
    assert sys.getswitchinterval() == python_s
    assert stats.steps == 210 and stats.overruns == 0  # not one cycle late for it
    # The one it hung in counts among the 5 not yet done.
    assert telemetry.dropped == stats.telemetry_dropped == 210 - telemetry.capacity
    assert stuck.cycles == list(range(telemetry.capacity))  # what waited arrives, in order
    assert "params" in stuck.events  # events are never dropped


class _Failing(Observer):
    def __init__(self) -> None:
        self.stopped = False

    def on_cycle(self, cycle) -> None:
        if cycle.index == 5:
            raise OSError("No space left on device")

    def stop(self) -> None:
        self.stopped = True


class _Counting(Observer):
    def __init__(self) -> None:
        self.cycles = 0

    def on_cycle(self, cycle) -> None:
        self.cycles += 1


def test_a_failing_observer_silences_only_itself_and_is_reported_at_stop(direct_data):
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    telemetry = Telemetry(loop, MessageBuilder(loop), capacity_s=100.0)
    failing, counting = _Failing(), _Counting()
    telemetry.add(failing)
    telemetry.add(counting)
    loop.add_observer(telemetry)
    loop.run(duration_s=1.0, lockstep=True)
    with pytest.raises(OSError, match="No space left"):
        loop.stop_observers()
    loop.backend.close()
    assert counting.cycles == 100 and failing.stopped  # the other heard everything; the failed one was closed


def test_the_loop_measures_its_lateness_compute_and_observers_on_its_clock(direct_data):
    """A virtual clock on which every 10th cycle's observers take 30 ms (3 periods) and DEP's compute
    takes no time: lateness and the observers' share come out as set, per cycle."""
    config = make_config(direct_data)
    clock = VirtualClock()
    loop = ControlLoop(config, create_backend(config), clock=clock, sleep=clock.sleep)

    def slow(cycle) -> None:
        clock.now += 0.03 if cycle.index % 10 == 0 else 0.002

    loop.run(duration_s=1.0, on_cycle=slow)
    timing = loop.stats.timing.summary_ms()
    assert set(timing) == {"late", "compute", "observers"}
    assert timing["compute"] == [0.0, 0.0, 0.0]  # the virtual clock does not move inside a cycle
    assert timing["observers"][0] == pytest.approx(2.0) and timing["observers"][2] == pytest.approx(30.0)
    assert timing["late"][0] == 0.0  # the missed deadlines are skipped, not caught up: the next starts on time
    assert loop.stats.overruns == 10


def test_a_sensor_with_no_reading_is_null_on_the_wire_and_the_readers_take_it(direct_data):
    """Strict JSON (orjson): NaN goes out as null, which JavaScript's JSON.parse and every other reader
    accept; the TUI draws it as no reading."""
    import dataclasses
    import json

    from myod.interfaces.tui.render import muscles_table, traces

    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    loop.run(duration_s=0.2, lockstep=True)
    cycle = loop.step()
    s, x = cycle.measurement.s.copy(), cycle.measurement.x.copy()
    s[2] = x[2] = np.nan
    cycle = dataclasses.replace(cycle, measurement=dataclasses.replace(cycle.measurement, s=s, x=x))
    payload = MessageBuilder(loop).state(cycle)
    loop.backend.close()
    assert b"NaN" not in payload
    state = json.loads(payload)
    assert state["s"][2] is None and state["x"][2] is None and state["s"][1] is not None
    assert muscles_table(state, 2, 20) is not None and traces([state, dict(state, time=state["time"] + 0.1)], 2, 120)
