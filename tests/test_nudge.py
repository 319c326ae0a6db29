"""A meta-controller's signal superimposed on y (``myod.control.nudge``): on the virtual arm in lockstep with
its counterfactual (the same run, no signal), and through a real Zenoh client to a real daemon."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import make_config, start_daemon, stop
from myod.control.loop import ControlLoop
from myod.control.nudge import LEASE_MAX_S, Nudge, NudgeError, parse_request
from myod.registry import create_backend
from myod.safety.supervisor import CommandRejected

NAMES = ["a", "b", "c"]


def test_requests_are_checked_whole_and_name_what_is_wrong():
    assert parse_request({"y": {"b": 0.2}}, NAMES).rows.tolist() == [[0.0, 0.2, 0.0]]
    pattern = parse_request({"pattern": {"dt": 0.1, "y": [[0, 0, 0], {"a": 1}]}, "lease_s": 1.0}, NAMES)
    assert pattern.rows.shape == (2, 3) and pattern.dt_s == 0.1 and pattern.lease_s == 1.0
    for request, said in (({"y": {"d": 1}}, "unknown or disconnected muscle d"),
                          ({"y": [1, 2]}, "a list of 3 numbers"),
                          ({"y": [1, float("nan"), 0]}, "y[1]: must be a finite number"),
                          ({"y": {"a": True}}, "y.a: must be a finite number"),
                          ({"y": [0, 0, 0], "lease_s": LEASE_MAX_S + 1}, "lease_s: 3 is outside (0, 2]"),
                          ({"y": [0, 0, 0], "pattern": {}}, "expected"),
                          ({"y": [0, 0, 0], "speed": 1}, "speed: unknown field"),
                          ({"pattern": {"dt": 0.0001, "y": [[0, 0, 0]]}}, "pattern.dt"),
                          ("nudge", "expected")):
        with pytest.raises(NudgeError, match=said.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
            parse_request(request, NAMES)


def test_the_signal_is_clipped_rate_limited_follows_its_pattern_and_decays_when_the_lease_runs_out():
    """Known answers at 100 Hz, nudge_max 0.3, 2 per second: 0.02 a cycle up to 0.3; a pattern's rows in turn;
    after the lease, down at the same rate to exactly 0, and inactive."""
    nudge = Nudge(3, 0.01)
    nudge.set(parse_request({"y": [0.8, -0.1, 0.0], "lease_s": 0.5}, NAMES), now=0.0)
    values = [nudge.step(0.01 * k, 0.3, 2.0).copy() for k in range(1, 31)]
    assert values[0].tolist() == pytest.approx([0.02, -0.02, 0.0])
    assert values[20].tolist() == pytest.approx([0.3, -0.1, 0.0])  # clipped at 0.3, -0.1 reached
    values = [nudge.step(0.01 * k, 0.3, 2.0).copy() for k in range(31, 80)]
    assert not nudge.active and values[-1].tolist() == [0.0, 0.0, 0.0]
    first_zero = next(k for k, v in enumerate(values) if not v.any()) + 31
    assert 0.5 < 0.01 * first_zero <= 0.5 + 0.3 / 2.0 + 0.02  # the lease, then 0.15 s of decay
    nudge.set(parse_request({"pattern": {"dt": 0.1, "y": [[0.1, 0, 0], [0.2, 0, 0]]}, "lease_s": 1.0}, NAMES), 1.0)
    assert nudge.target(1.05).tolist() == [0.1, 0, 0] and nudge.target(1.15).tolist() == [0.2, 0, 0]
    assert nudge.target(1.9).tolist() == [0.2, 0, 0] and not nudge.target(2.01).any()  # held, then the lease


def _still_arm(default_data, seed: int = 5):
    config = make_config(default_data, **{"backend.name": "sim", "dep.kappa": 0.001, "seed": seed})
    loop = ControlLoop(config, create_backend(config))
    return config, loop


def _run(loop, seconds: float, renew: dict | None = None, until_s: float | None = None) -> list:
    """``seconds`` of lockstep cycles; ``renew``: the request sent every 0.25 s until robot time ``until_s``."""
    cycles = []
    for _ in range(round(seconds / loop.period_s)):
        now = loop.stats.robot_time_s
        if renew is not None and now < until_s and round(now / loop.period_s) % 25 == 0:
            loop.submit_nudge(renew)
        cycles.append(loop.step())
    return cycles


def test_a_nudge_moves_the_still_arm_through_the_watchdog_and_ends_when_the_client_stops(default_data):
    """The counterfactual is the same seeded run with no signal. With kappa near 0 the arm barely moves by
    itself; biceps nudged to -0.8 (clipped to -0.3) shortens by that much of its range while the client renews,
    its set point never steps faster than the watchdog allows nor leaves its bounds, and 0.5 s (the lease)
    plus 0.15 s (the decay) after the last renewal nothing is superimposed any more."""
    config, plain = _still_arm(default_data)
    _, nudged = _still_arm(default_data)
    biceps = config.muscle_names.index("biceps")
    try:
        _run(plain, 1.0)
        _run(nudged, 1.0)
        first = nudged.submit_nudge({"y": {"biceps": -0.8}, "lease_s": 0.5})
        control = _run(plain, 3.0)
        cycles = _run(nudged, 3.0, renew={"y": {"biceps": -0.8}, "lease_s": 0.5}, until_s=2.5)
        assert "clipped to +-0.3: biceps" in first.result(timeout=1)
    finally:
        plain.backend.close()
        nudged.backend.close()
    during = [c for c in cycles if 1.5 <= c.measurement.time <= 2.4]
    assert all(c.nudge is not None and c.nudge[biceps] == pytest.approx(-0.3) for c in during)
    moved = np.mean([c.command.setpoint[biceps] for c in during]) - np.mean(
        [c.command.setpoint[biceps] for c in control if 1.5 <= c.measurement.time <= 2.4])
    assert moved == pytest.approx(-0.3, abs=0.05)
    assert abs(np.mean([c.measurement.l[biceps] for c in during]) -
               np.mean([c.measurement.l[biceps] for c in control if 1.5 <= c.measurement.time <= 2.4])) > 0.15
    ended = [c.measurement.time for c in cycles if c.nudge is None and c.measurement.time > 2.0]
    assert ended and 2.5 + 0.5 - 0.26 < ended[0] <= 2.5 + 0.5 + 0.15 + 0.02  # (renewed every 0.25 s)
    setpoints = np.array([c.command.setpoint for c in cycles])
    max_step = config.safety.setpoint_rate_per_s * config.period_s
    assert np.abs(np.diff(setpoints, axis=0)).max() <= max_step + 1e-12
    assert setpoints.max() <= 1.0 and setpoints.min() >= -1.0 - config.safety.reflex_reach
    assert nudged.backend.ground_truth()["dislocations"] == 0
    assert nudged.events.counts.get("nudge") == 1 and nudged.events.counts.get("nudge_end") == 1


def test_a_nudge_is_refused_unless_running_and_ends_at_once_on_a_hold(default_data):
    config, loop = _still_arm(default_data)
    try:
        _run(loop, 0.5)
        loop.command("hold")
        refused = loop.submit_nudge({"y": {"biceps": 0.2}})
        _run(loop, 0.05)
        with pytest.raises(CommandRejected, match="nudge: only while RUNNING .*state PAUSED"):
            refused.result(timeout=1)
        loop.command("resume")
        loop.submit_nudge({"y": {"biceps": 0.2}, "lease_s": 2.0})
        assert any(c.nudge is not None for c in _run(loop, 0.3))
        loop.command("hold")
        after = _run(loop, 0.1)
    finally:
        loop.backend.close()
    ended = [e for e in loop.events.recent if e.kind == "nudge_end"]
    assert all(c.nudge is None for c in after) and len(ended) == 1 and "not running" in ended[0].message


def test_a_recording_keeps_the_imposed_signal_on_its_own_channel(default_data, tmp_path):
    """Analyses tell imposed motion from DEP's: the state carries ``nudge`` while there is one, and the
    recording has a ``myod/arm/nudge`` channel with exactly the nudged cycles."""
    from myod.analysis import analyze
    from myod.interfaces.record import LoopRecorder, read_messages

    config, loop = _still_arm(default_data)
    path = tmp_path / "nudged.mcap"
    loop.add_observer(LoopRecorder(path, config, loop))

    def renew(cycle) -> None:
        if 0.5 <= cycle.measurement.time < 1.0:
            loop.submit_nudge({"y": {"triceps": 0.1}, "lease_s": 0.2})
    try:
        loop.run(duration_s=2.0, lockstep=True, on_cycle=renew)
    finally:
        loop.stop_observers()
        loop.backend.close()
    messages = list(read_messages(path))
    nudges = [m for topic, _, m in messages if topic.endswith("/nudge")]
    states = [m for topic, _, m in messages if topic.endswith("/state")]
    triceps = config.muscle_names.index("triceps")
    assert nudges and all(m["schema"] == "myod.nudge/1" and m["nudge"][triceps] > 0 for m in nudges)
    assert [m["time"] for m in nudges] == [m["time"] for m in states if "nudge" in m]
    assert 0.5 < nudges[0]["time"] < 0.6 and 1.0 < nudges[-1]["time"] <= 1.0 + 0.2 + 0.05 + 0.02
    assert max(m["nudge"][triceps] for m in nudges) == pytest.approx(0.1)
    rec = analyze.load(path)  # what an analysis sees: which cycles were imposed on
    assert list(rec.t[rec.nudged]) == [m["time"] for m in nudges]
    later = rec.between(1.5, 2.0)
    assert len(later.nudged) == len(later.t) and not later.nudged.any()


@pytest.mark.realtime
def test_a_nudge_through_a_real_zenoh_client_moves_the_daemons_arm_and_decays_and_read_only_refuses(tmp_path):
    """A real daemon and a real client in another process's place: the signal shows in the state the daemon
    publishes (clipped to nudge_max), goes after the client stops, and a read-only daemon refuses it."""
    from myod.interfaces.client import MyodClient, MyodError
    from conftest import free_port, tripped_by_load, wait_alive

    port = free_port()
    daemon = start_daemon(tmp_path, port, {"dep": {"kappa": 0.05}})
    try:
        with MyodClient(f"tcp/127.0.0.1:{port}", timeout_s=5.0) as client:
            assert wait_alive(client.session)
            states: list[dict] = []
            client.subscribe_state("arm", states.append)
            assert client.params("arm")["nudge_max"]["value"] == 0.3  # a bound of the tunables table
            reply = {}
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                reply = client.nudge("arm", {"biceps": 0.9}, lease_s=0.3)
                time.sleep(0.1)
            assert reply["ok"] and "clipped to +-0.3: biceps" in reply["message"]
            nudged = [s for s in states if s.get("nudge")]
            biceps = nudged[-1]["muscles"].index("biceps")
            assert nudged and max(s["nudge"][biceps] for s in nudged) == pytest.approx(0.3)
            time.sleep(1.5)
            assert "nudge" not in states[-1], states[-1].get("nudge")
            assert states[-1]["state"] == "RUNNING" or tripped_by_load(states[-1]["reason"]), states[-1]["reason"]
    finally:
        out, err = stop(daemon)
    assert "dislocations            0" in out, out[-2000:]
    port = free_port()
    read_only = start_daemon(tmp_path, port, {"zenoh": {"read_only": True}})
    try:
        with MyodClient(f"tcp/127.0.0.1:{port}", timeout_s=5.0) as client:
            assert wait_alive(client.session)
            with pytest.raises(MyodError, match=r"nudge is refused on this daemon \(zenoh.read_only\)"):
                client.nudge("arm", {"biceps": 0.1})
    finally:
        stop(read_only)
