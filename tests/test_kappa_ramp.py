"""myod run --find-kappa: the stairs, the onset they find on the virtual arm, and every way the ramp is
stopped (a hold, an E-stop, an operator's own kappa, no onset in its range)."""

from __future__ import annotations

import json
import re
import subprocess
import time
from dataclasses import replace

import numpy as np
import pytest

from conftest import MYOD, make_config, summary_of
from myod.control.kappa_ramp import KappaRamp, RampPlan
from myod.control.loop import ControlLoop
from myod.interfaces.messages import MessageBuilder
from myod.registry import create_backend


def _loop(default_data, seed: int = 0):
    config = make_config(default_data, **{"backend.name": "sim", "seed": seed})
    return ControlLoop(config, create_backend(config))


@pytest.fixture
def loop(default_data):
    """The virtual arm's loop in lockstep (seed 0), its backend closed afterwards."""
    loop = _loop(default_data)
    yield loop
    loop.backend.close()


def _until(loop, ramp, done, limit_s: float = 300.0) -> list:
    """Lockstep cycles through the ramp until ``done(cycle)`` (or the ramp ends, or ``limit_s``)."""
    cycles = []
    for _ in range(round(limit_s / loop.period_s)):
        cycle = loop.step()
        ramp.on_cycle(cycle)
        cycles.append(cycle)
        if done(cycle) or ramp.done:
            break
    return cycles


def test_a_plan_is_checked_whole():
    assert RampPlan.parse("0.01:0.6:0.01") == RampPlan(0.01, 0.6, 0.01, 10.0)
    for bad in ("0.01:0.6", "a:b:c", "0.6:0.01:0.01", "0:0.5:0.01", "0.01:0.5:0", "0.01:0.5:1", "0.01:nan:0.01"):
        with pytest.raises(ValueError, match="--find-kappa"):
            RampPlan.parse(bad)
    with pytest.raises(ValueError, match="dwell"):
        RampPlan.parse("0.01:0.6:0.01", dwell_s=0.5)


def test_the_ramp_climbs_in_stairs_and_stops_at_the_onset_on_the_virtual_arm(loop):
    ramp = KappaRamp(loop, RampPlan(0.01, 0.6, 0.01, 10.0))
    cycles = _until(loop, ramp, lambda cycle: False)
    assert ramp.done and ramp.kappa_c is not None, ramp.outcome
    # explore's sweep finds 0.066 on this arm (docs/explore.md); the ramp reads a little later
    assert 0.05 < ramp.kappa_c < 0.1 and loop.kappa_c == ramp.kappa_c
    running = [c.params["kappa"] for c in cycles if c.state == "RUNNING"]
    assert running[0] == 0.01  # not one cycle at the config's 0.4
    changes = [b - a for a, b in zip(running, running[1:]) if b != a]
    assert changes and all(abs(step - 0.01) < 1e-9 for step in changes)  # one stair at a time, up
    held = len(running) - running.index(running[-1])
    assert held >= 0.99 * 10.0 / loop.period_s  # the last stair lasted its dwell
    assert loop.events.counts.get("kappa_c") == 1 and loop.backend.ground_truth()["dislocations"] == 0


def test_one_stair_shaken_from_outside_is_not_an_onset(loop):
    """A bump (a hand, a door) moves the sensors during one stair only: the ramp climbs on."""
    ramp = KappaRamp(loop, RampPlan(0.01, 0.6, 0.01, 2.0))
    for _ in range(round(12.0 / loop.period_s)):
        cycle = loop.step()
        if cycle.params["kappa"] == 0.03:
            shaken = cycle.measurement.x + 0.1 * np.sin(cycle.index / 10)
            cycle = replace(cycle, measurement=replace(cycle.measurement, x=shaken))
        ramp.on_cycle(cycle)
    assert max(ramp.amplitudes) > 10 * min(ramp.amplitudes)  # the bump was seen ...
    assert not ramp.done and ramp.kappas[2:4] == [0.03, 0.04]  # ... and passed over


@pytest.mark.parametrize("action", ["hold", "estop"])
def test_a_hold_or_an_estop_aborts_the_ramp_and_puts_kappa_back(loop, action):
    ramp = KappaRamp(loop, RampPlan(0.01, 0.6, 0.01, 2.0))
    _until(loop, ramp, lambda cycle: cycle.params["kappa"] >= 0.04)
    loop.command(action)
    _until(loop, ramp, lambda cycle: False, limit_s=1.0)
    assert ramp.done and ramp.kappa_c is None and ramp.outcome.startswith("aborted: the loop left RUNNING")
    assert loop.controller.kappa == 0.01
    if action == "hold":
        loop.command("resume")
    else:
        loop.command("clear_fault")
        loop.command("resume")
    cycles = _until(loop, ramp, lambda cycle: False, limit_s=5.0)
    assert {c.params["kappa"] for c in cycles} == {0.01}  # it does not climb again on resume
    assert loop.events.counts.get("kappa_ramp_aborted") == 1 and loop.kappa_c is None


def test_a_sensor_without_a_valid_reading_aborts_the_ramp_and_puts_kappa_back(loop):
    """The onset is judged on every sensor: one without data (a board gone quiet, a latched motor) is no
    reason to climb on blind, whatever the loop's own rules do with that motor."""
    biceps = loop.config.muscle_names.index("biceps")
    ramp = KappaRamp(loop, RampPlan(0.01, 0.6, 0.01, 2.0))
    _until(loop, ramp, lambda cycle: cycle.params["kappa"] >= 0.03)
    cycle = loop.step()
    valid = cycle.measurement.valid.copy()
    valid[biceps] = False
    ramp.on_cycle(replace(cycle, measurement=replace(cycle.measurement, valid=valid)))
    assert ramp.done and ramp.outcome == "aborted: no valid reading from biceps: the onset is judged on every sensor"
    assert loop.controller.kappa == 0.01


def test_an_operators_kappa_stops_the_ramp_and_is_kept(loop):
    ramp = KappaRamp(loop, RampPlan(0.01, 0.6, 0.01, 2.0))
    _until(loop, ramp, lambda cycle: cycle.params["kappa"] >= 0.03)
    loop.apply_params({"kappa": 0.2})  # as the TUI's + key would, through the requests
    _until(loop, ramp, lambda cycle: False, limit_s=1.0)
    assert ramp.done and "changed to 0.2 by someone else" in ramp.outcome and loop.controller.kappa == 0.2


def _find(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*MYOD, "run", "--backend", "sim", "--lockstep", "--no-zenoh", *args],
                          capture_output=True, text=True, timeout=300)


def test_find_kappa_reports_kappa_c_and_ends_the_run():
    proc = _find("--find-kappa")
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = re.search(r"find-kappa: kappa_c ([0-9.]+).*keep it for the TUI: dep.kappa_c: ([0-9.]+)", proc.stderr)
    assert found and 0.05 < float(found.group(2)) < 0.1
    summary = summary_of(proc.stdout)
    assert summary["state"] == "SAFE_HOLD (shutdown)" and summary["dislocations"] == "0"
    assert float(summary["control_time_s"]) < 200  # it ended at the onset, not at the top of its range


def test_find_kappa_without_an_onset_in_its_range_exits_5_with_kappa_back_at_its_start():
    proc = _find("--find-kappa", "0.01:0.03:0.01", "--find-kappa-dwell", "2")
    assert proc.returncode == 5, proc.stderr[-2000:]
    assert "no self-excitation up to kappa 0.03" in proc.stderr and "kappa back to 0.01" in proc.stderr


def test_a_run_that_ends_before_its_ramp_says_so_and_exits_5():
    proc = _find("--find-kappa", "--duration", "20")
    assert proc.returncode == 5 and "the run ended before the ramp did (raise --duration)" in proc.stderr


@pytest.mark.parametrize("args, says", [
    (["--find-kappa", "0.3:0.1:0.01"], "--find-kappa '0.3:0.1:0.01'"),
    (["--find-kappa", "--find-kappa-dwell", "0"], "--find-kappa-dwell"),
])
def test_a_bad_ramp_is_a_config_error_before_anything_is_armed(args, says):
    proc = _find(*args)
    assert proc.returncode == 2 and says in proc.stderr, proc.stderr


def test_the_state_message_carries_kappa_c_from_the_config_and_from_a_ramp(default_data):
    config = make_config(default_data, **{"backend.name": "sim", "dep.kappa_c": 0.07})
    loop = ControlLoop(config, create_backend(config))
    try:
        builder = MessageBuilder(loop)
        assert json.loads(builder.state(loop.step()))["kappa_c"] == 0.07
        loop.kappa_c = 0.066  # as a ramp's result sets it
        assert json.loads(builder.state(loop.step()))["kappa_c"] == 0.066
    finally:
        loop.backend.close()
    plain = _loop(default_data)
    try:
        assert json.loads(MessageBuilder(plain).state(plain.step()))["kappa_c"] is None
    finally:
        plain.backend.close()


@pytest.mark.realtime
def test_an_estop_from_a_zenoh_client_aborts_a_real_daemons_ramp(tmp_path):
    """A real daemon climbing in real time; a real client presses E-stop on the second stair: the ramp
    ends there, kappa goes back to FROM, and the run ends with exit 5 (no kappa_c), never having climbed on."""
    from conftest import free_port, start_daemon, wait_alive
    from myod.interfaces.client import MyodClient

    port = free_port()
    proc = start_daemon(tmp_path, port, {"backend": {"name": "sim"}},
                        args=("--find-kappa", "0.01:0.3:0.01", "--find-kappa-dwell", "2"))
    try:
        with MyodClient(f"tcp/127.0.0.1:{port}") as client:
            assert wait_alive(client.session), "daemon did not come up"
            deadline = time.monotonic() + 60
            while client.params("arm")["kappa"]["value"] < 0.02 and time.monotonic() < deadline:
                time.sleep(0.1)
            client.command("arm", "estop")
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 5, err[-2000:]
    assert "find-kappa aborted: the loop left RUNNING (ESTOP" in err and "kappa back to 0.01" in err
    stairs = re.search(r"'stairs': (\[.*?\]\])", out)
    assert stairs and max(k for k, _ in json.loads(stairs.group(1))) <= 0.02
    assert "kappa = 0.03" not in err  # it never climbed past the stair it was on


def test_myod_runs_live_status_shows_kappa_against_kappa_c_when_known(default_data):
    from rich.console import Console

    from myod.interfaces.status import StatusTracker, status_table

    def shown(**changes) -> str:
        config = make_config(default_data, **{"backend.name": "sim", **changes})
        loop = ControlLoop(config, create_backend(config))
        try:
            tracker = StatusTracker(loop, loop.backend, MessageBuilder(loop))
            tracker.on_cycle(loop.step())
            console = Console(record=True, width=100)
            console.print(status_table(tracker.snapshot(), config.robot, config.backend.name))
            return console.export_text()
        finally:
            loop.backend.close()
    assert "0.4 / 40   (6.1x kappa_c 0.066)" in shown(**{"dep.kappa_c": 0.066})
    assert "kappa_c" not in shown()
