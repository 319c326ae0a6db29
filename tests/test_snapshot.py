"""Snapshots are untrusted input (``myod.control.snapshot``): a hostile or damaged one is refused with
exit 2 naming the field, before anything is armed and before any frame is sent."""

from __future__ import annotations

import copy
import json
import subprocess

import pytest

from conftest import MYOD, REPO, make_config
from myod.config import ConfigError
from myod.control.loop import ControlLoop
from myod.control.snapshot import check_snapshot
from myod.interfaces.record import Recorder, read_attachments
from myod.registry import create_backend


@pytest.fixture(scope="module")
def recorded():
    """A real snapshot and config from a short lockstep run of the virtual arm."""
    import yaml

    from myod.config import DEFAULT_CONFIG

    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["backend"]["name"] = "sim"
    config = make_config(data)
    loop = ControlLoop(config, create_backend(config))
    cycles = []
    loop.run(duration_s=1.0, lockstep=True, on_cycle=cycles.append)
    return config, json.loads(json.dumps(loop.snapshot(cycles[-1])))


DELETE = object()  # the field is left out

HOSTILE = [
    (("watchdog", "_last", 3), float("nan"), "snapshot.watchdog._last[3]: must be finite"),
    (("watchdog", "_last", 0), 5.0, "snapshot.watchdog._last[0]: 5 is outside"),
    (("watchdog", "slack_time", 2), -1e9, "snapshot.watchdog.slack_time[2]: -1e+09 is outside"),
    (("watchdog", "reflex", 1), "yes", "snapshot.watchdog.reflex[1]: expected true or false"),
    (("controller", "C", 0, 0), float("nan"), "snapshot.controller.C[0][0]: must be finite"),
    (("controller", "C", 1, 2), 1e300, "snapshot.controller.C[1][2]: 1e+300 is outside"),
    (("cycle",), 10**30, "snapshot.cycle: 1e+30 is outside"),
    (("cycle",), 3.5, "snapshot.cycle: expected an integer, got float"),
    (("cycle",), 10**12, None),  # the upper bound itself is valid
    (("controller", "x_prev"), "x", "snapshot.controller.x_prev: expected a list of 11, got str"),
    (("time",), float("nan"), "snapshot.time: must be finite"),
    (("params", "kappa"), float("inf"), "snapshot.params: kappa: must be finite"),
    (("robot", "mj_state", 7), float("nan"), "snapshot.robot.mj_state[7]: must be finite"),
    # Each field of the controller's and the watchdog's state: its type, its range, its presence.
    (("controller",), [], "snapshot.controller: expected an object"),
    (("controller", "t"), DELETE, "snapshot.controller.t: missing"),
    (("controller", "xs"), DELETE, "snapshot.controller.xs: missing"),
    (("controller", "t"), 1.5, "snapshot.controller.t: expected an integer, got float"),
    (("controller", "t"), -1, "snapshot.controller.t: -1 is outside [0,"),
    (("controller", "t"), 0, None),  # the lower bound itself is a valid count of updates
    (("controller", "Cd"), [[0.0] * 11] * 3, "snapshot.controller.Cd: expected 11 rows"),
    (("controller", "Cd", 4, 5), 2e6, "snapshot.controller.Cd[4][5]: 2e+06 is outside [-1e+06, 1e+06]"),
    (("controller", "Cd", 4, 5), -2e6, "snapshot.controller.Cd[4][5]: -2e+06 is outside [-1e+06, 1e+06]"),
    (("controller", "x_prev"), [0.0] * 3, "snapshot.controller.x_prev: expected a list of 11, got 3"),
    (("controller", "x_prev", 2), 5e3, "snapshot.controller.x_prev[2]: 5000 is outside [-1000, 1000]"),
    (("controller", "x_prev"), None, None),  # before the first update there is none
    (("controller", "xdots"), {}, "snapshot.controller.xdots: expected a list"),
    (("controller", "xdots", 0, 1), -5e3, "snapshot.controller.xdots[0][1]: -5000 is outside [-1000, 1000]"),
    (("controller", "xs", 0, 1), 5e3, "snapshot.controller.xs[0][1]: 5000 is outside [-1000, 1000]"),
    (("watchdog",), 3, "snapshot.watchdog: expected an object"),
    (("watchdog", "over_tension"), DELETE, "snapshot.watchdog.over_tension: missing"),
    (("watchdog", "reflex_count"), DELETE, "snapshot.watchdog.reflex_count: missing"),
    (("watchdog", "slack_time", 0), -0.5, "snapshot.watchdog.slack_time[0]: -0.5 is outside [0, 1e+06]"),
    (("watchdog", "slack_time", 0), 2e6, "snapshot.watchdog.slack_time[0]: 2e+06 is outside [0, 1e+06]"),
    (("watchdog", "_last", 1), -3.5, "snapshot.watchdog._last[1]: -3.5 is outside [-2, 1]"),
    (("watchdog", "over_tension", 4), 1, "snapshot.watchdog.over_tension[4]: expected true or false"),
    (("watchdog", "release_blocked", 4), None, "snapshot.watchdog.release_blocked[4]: expected true or false"),
    (("watchdog", "reflex_count"), 2.5, "snapshot.watchdog.reflex_count: expected an integer, got float"),
    (("watchdog", "reflex_count"), -1, "snapshot.watchdog.reflex_count: -1 is outside [0,"),
]


@pytest.mark.parametrize("path, value, message", HOSTILE)
def test_each_hostile_field_is_refused_by_name(recorded, path, value, message):
    config, good = recorded
    check_snapshot(good, config)  # the control: the real one passes
    bad = copy.deepcopy(good)
    node = bad
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    if message is None:  # a value at the edge of what is valid
        check_snapshot(bad, config)
        return
    with pytest.raises(ConfigError, match="snapshot is refused") as info:
        check_snapshot(bad, config)
    assert message in str(info.value)


def test_a_snapshot_for_another_arm_is_refused(recorded):
    config, good = recorded
    bad = copy.deepcopy(good)
    bad["watchdog"]["_last"] = bad["watchdog"]["_last"][:5]
    with pytest.raises(ConfigError, match=r"snapshot.watchdog._last: expected a list of 11, got 5"):
        check_snapshot(bad, config)


def test_resuming_a_hostile_recording_on_the_motor_boards_sends_no_frame(recorded, tmp_path):
    """The issue's case: a recording whose last set point is NaN, resumed on the motor-board profile
    (sim-motor, its traffic logged): exit 2 naming the field, and not one frame on the bus."""
    config, good = recorded
    bad = copy.deepcopy(good)
    bad["watchdog"]["_last"][4] = float("nan")
    bad["robot"] = None
    path = tmp_path / "hostile.mcap"
    recorder = Recorder(path, "arm", (REPO / "configs" / "motorboard-sim.yaml").read_text())
    recorder.write("snapshot", "myod.snapshot/1", json.dumps(bad), 1.0)
    recorder.close()
    assert "config.yaml" in read_attachments(path)
    can_log = tmp_path / "traffic.log"
    proc = subprocess.run(MYOD + ["run", "--resume", str(path), "--controller-only", "--lockstep", "--duration", "1",
                                  "--no-zenoh", "--can-log", str(can_log)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "snapshot.watchdog._last[4]: must be finite" in proc.stderr
    assert not can_log.exists() or can_log.read_text().strip() == ""


@pytest.mark.parametrize("config_name", ["sim.yaml", "motorboard-sim.yaml"])
def test_a_nan_set_point_never_reaches_a_frame_on_either_profile(config_name):
    """Whatever gets past the checks upstream: myod's boards get HOLD for that board (no NaN, no
    traceback), the motor boards duty 0 for that motor."""
    import numpy as np

    from myod.backend import Command
    from myod.config import load_config

    config = load_config(REPO / "configs" / config_name)
    backend = create_backend(config)
    sent = []
    try:
        for transport in getattr(backend, "transports", [backend.transport]):
            real = transport.send
            transport.send = lambda msg, real=real: (sent.append(msg), real(msg))[1]
        setpoint = np.zeros(len(config.muscles))
        setpoint[4] = np.nan
        backend.read()
        backend.write(Command(setpoint))
        for msg in sent:
            frame = backend.protocol.decode(msg)  # every frame in its DBC's ranges: no NaN anywhere
            assert all(v == v for v in frame.signals.values()), frame
        if config_name == "sim.yaml":
            from drivers import protocol as proto

            modes = {f.node: f.signals["Mode"] for f in map(backend.protocol.decode, sent) if f.kind == "Setpoints"}
            assert modes[proto.board_of(config.muscles[4].id)] == proto.MODE_HOLD
            assert sorted(set(modes.values())) == [proto.MODE_HOLD, proto.MODE_POSITION]
        else:
            assert backend.duty[4] == 0.0
    finally:
        backend.close()
