"""Scenarios: every file loads and runs on the virtual arm, schedules act on the physics, bad files are
named, and a recorded run can be resumed exactly."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import yaml

from conftest import REPO, make_config
from myod.registry import create_backend
from myod.config import ConfigError, load_config
from myod.control.loop import ControlLoop
from myod.analysis.measures import dominant_frequency
from myod.interfaces.record import read_attachments, read_messages
from sim_backend.scenarios import Bottle, apply_scenario, load_scenario, scenario_names

MYOD = [sys.executable, "-m", "myod.cli"]
PAPER = {"free", "handshake", "pendulum", "bottle-horizontal", "bottle-vertical", "post", "stop-release"}


def scenario_loop(data, name, **changes):
    config = apply_scenario(make_config(data, **changes), name)
    backend = create_backend(config)
    return ControlLoop(config, backend), backend


def test_the_papers_scenarios_are_all_there():
    assert PAPER <= set(scenario_names())


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_runs_on_the_virtual_arm(direct_data, name):
    loop, backend = scenario_loop(direct_data, name)
    assert np.allclose(loop.controller.C, 0)  # always the same controller, from C = 0
    loop.run(duration_s=2.0, lockstep=True)
    truth = backend.ground_truth()
    assert truth["scenario"] == name and truth["dislocations"] == 0
    physics = load_scenario(name).physics(name)
    if physics.load is not None and physics.load.type == "pendulum":
        assert len(truth["weight_position_m"]) == 3
    if physics.load is not None and physics.load.type == "bottle":
        assert len(truth["slosh_m"]) == 2
    if physics.post is not None:
        assert len(truth["post_tilt_rad"]) == 2


def test_a_scenario_through_the_can_path_too(default_data):
    loop, backend = scenario_loop(default_data, "pendulum")
    try:
        loop.run(duration_s=1.0, lockstep=True)
        assert "weight_position_m" in backend.ground_truth()
    finally:
        backend.close()


def test_scenarios_only_for_simulators_and_unknown_names_listed():
    with pytest.raises(ConfigError, match="backend 'can' is not a simulator"):
        apply_scenario(load_config(REPO / "configs" / "sim-tcp.yaml"), "pendulum")
    with pytest.raises(ConfigError, match="unknown scenario 'swing'.*pendulum"):
        load_scenario("swing")


def test_a_bad_scenario_file_names_the_file_and_the_key(tmp_path, monkeypatch):
    import sim_backend.scenarios as scenarios

    monkeypatch.setattr(scenarios, "SCENARIO_DIR", tmp_path)
    (tmp_path / "heavy.yaml").write_text("description: x\nload: {type: pendulum, mass_kg: -1}\n")
    with pytest.raises(ConfigError, match=r"heavy.yaml(.|\n)*load.*mass_kg"):
        load_scenario("heavy")
    (tmp_path / "late.yaml").write_text("description: x\nschedule: [{action: string_length, at: 3, length_m: 0.1}]\n")
    with pytest.raises(ConfigError, match="string_length needs a pendulum"):
        load_scenario("late")


def test_a_scenario_file_of_ones_own_by_path_extends_a_shipped_one(tmp_path):
    own = tmp_path / "long-string.yaml"
    own.write_text("description: x\nextends: pendulum\nload: {length_m: 0.7}\nschedule: []\n")
    scenario = load_scenario(str(own))
    assert scenario.load == {"type": "pendulum", "mass_kg": 0.3, "length_m": 0.7} and scenario.schedule == []
    config = apply_scenario(load_config(REPO / "configs" / "sim.yaml"), str(own))
    assert config.backend.options["scenario"]["load"]["length_m"] == 0.7
    with pytest.raises(ConfigError, match="no such file '.*missing.yaml'"):
        load_scenario(str(tmp_path / "missing.yaml"))


def test_every_claim_has_a_control_that_differs_only_in_the_thing_under_test():
    claims = {name: load_scenario(name).control for name in scenario_names() if load_scenario(name).control}
    assert PAPER - {"free"} <= set(claims)  # every paper scenario but the free arm has one
    differs = {"pendulum": {"load", "schedule"}, "post": {"schedule"}, "post-bottle": {"schedule"},
               "handshake": {"schedule"}, "stop-release": {"schedule"}}
    for name, control in claims.items():
        run, other = load_scenario(name).model_dump(), load_scenario(control).model_dump()
        changed = {key for key in run if run[key] != other[key]} - {"description", "control"}
        if name.startswith("bottle"):
            assert changed == {"load"} and other["load"]["damping_ratio"] == 1.0, name  # the water damped
        else:
            assert changed == differs[name], (name, changed)
        assert other["control"] is None  # a control is not itself a claim


def test_a_control_that_does_not_exist_is_named(tmp_path, monkeypatch):
    import sim_backend.scenarios as scenarios

    monkeypatch.setattr(scenarios, "SCENARIO_DIR", tmp_path)
    (tmp_path / "free.yaml").write_text("description: x\ncontrol: nothing\n")
    with pytest.raises(ConfigError, match="free.yaml: control: no scenario 'nothing'"):
        load_scenario("free")


def test_a_scenario_never_sets_the_controller(tmp_path, monkeypatch):
    """One controller for every scenario: kappa or a period per scenario would encode the answer."""
    import sim_backend.scenarios as scenarios

    monkeypatch.setattr(scenarios, "SCENARIO_DIR", tmp_path)
    (tmp_path / "tuned.yaml").write_text("description: x\nkappa: 0.2\n")
    with pytest.raises(ConfigError, match="kappa"):
        load_scenario("tuned")


def test_extends_merges_the_parent():
    half = load_scenario("bottle-horizontal-half")
    assert half.load == {"type": "bottle", "orientation": "horizontal", "fill": 0.5}
    assert half.duration_s == load_scenario("bottle-horizontal").duration_s


def test_slosh_model_follows_the_formulas():
    upright = Bottle(type="bottle", orientation="vertical", fill=0.25, radius_m=0.03, length_m=0.16)
    h = 0.04
    w = math.sqrt(9.81 * 1.841 / 0.03 * math.tanh(1.841 * h / 0.03))
    assert upright.slosh_frequency_hz() == pytest.approx(w / (2 * math.pi))
    lying = Bottle(type="bottle", orientation="horizontal", fill=0.5, radius_m=0.03, length_m=0.16)
    depth = 0.5 * 0.06
    w_along = math.sqrt(math.pi * 9.81 / 0.16 * math.tanh(math.pi * depth / 0.16))
    assert lying.slosh_frequency_hz() == pytest.approx(w_along / (2 * math.pi))
    # More water: a heavier slosh mass and a faster mode (the paper's long-lived shaking).
    quarter = Bottle(type="bottle", orientation="horizontal", fill=0.25)
    assert lying.slosh()[0] > quarter.slosh()[0] and lying.slosh_frequency_hz() > quarter.slosh_frequency_hz()


def free_swing_hz(model: mujoco.MjModel, data: mujoco.MjData, qpos_adr: int, steps: int) -> float:
    """The frequency a coordinate whose rest is 0 swings at, left alone from its present state: its
    upward zero crossings over the run (far finer than a spectrum's bins, and not fooled by a decay)."""
    x = np.empty(steps)
    for i in range(steps):
        mujoco.mj_step(model, data)
        x[i] = data.qpos[qpos_adr]
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0)) * model.opt.timestep
    return (len(up) - 1) / (up[-1] - up[0])


@pytest.mark.parametrize("name", ["bottle-horizontal", "bottle-vertical-half"])
def test_the_bottle_water_rings_at_its_slosh_frequency(name):
    """The slosh mass as built into the model oscillates at the formula's frequency in each of its two
    directions (a bottle held by a fixed hand, so that no arm mode mixes in; its 5 % damping lowers it
    by 0.1 %)."""
    from sim_backend.scenarios import add_to_spec

    spec = mujoco.MjSpec()
    spec.worldbody.add_body(name="hand", pos=[0, 0, 1])
    physics = load_scenario(name).physics(name)
    add_to_spec(spec, physics)
    model = spec.compile()
    data = mujoco.MjData(model)
    for axis, w in physics.load.slosh()[1]:
        mujoco.mj_resetData(model, data)
        adr = model.joint(f"scenario/slosh_{axis}").qposadr[0]
        data.qpos[adr] = 0.01
        assert free_swing_hz(model, data, adr, 10000) == pytest.approx(w / (2 * math.pi), rel=0.005), axis
    assert physics.load.slosh_frequency_hz() == pytest.approx(physics.load.slosh()[1][0][1] / (2 * math.pi))


@pytest.mark.parametrize("length_m", [0.35, 0.18, 0.7])
def test_the_pendulums_known_answer_is_the_models_own(length_m):
    """The weight swinging from a fixed pivot, nothing else: the frequency the analyses compare with is
    the one the built model swings at (string plus the weight's radius, the sphere turning with it), not
    the string's alone (0.843 Hz at 35 cm, 4 % off)."""
    from sim_backend.scenarios import Pendulum, add_to_spec

    spec = mujoco.MjSpec()
    spec.worldbody.add_body(name="hand", pos=[0, 0, 1.5]).add_site(name="tip")
    physics = load_scenario("pendulum").physics("pendulum")
    physics.load.length_m = length_m
    add_to_spec(spec, physics)
    model = spec.compile()
    data = mujoco.MjData(model)
    adr = model.joint("scenario/weight").qposadr[0]
    mujoco.mj_forward(model, data)
    knot_to_tip = data.site("tip").xpos - data.site("scenario/weight_knot").xpos
    assert np.linalg.norm(knot_to_tip) == pytest.approx(length_m, abs=1e-9)  # hung taut: no drop at the start
    d, angle = length_m + Pendulum.WEIGHT_RADIUS_M, 0.05
    data.qpos[adr] += d * math.sin(angle)
    data.qpos[adr + 2] += d * (1 - math.cos(angle))
    measured = free_swing_hz(model, data, adr, 30000)
    assert measured == pytest.approx(physics.load.frequency_hz(), rel=0.002)
    assert abs(measured - math.sqrt(9.81 / length_m) / (2 * math.pi)) > 0.015 * measured  # the string alone: wrong


def test_the_string_is_shortened_on_schedule(direct_data):
    loop, backend = scenario_loop(direct_data, "pendulum", **{"dep.kappa": 1e-3})
    runtime = backend.arm.scenario
    assert runtime.string_length(0.0) == pytest.approx(0.35)
    assert runtime.string_length(91.0) == pytest.approx(0.35 + (0.18 - 0.35) * 0.5)
    assert runtime.string_length(95.0) == pytest.approx(0.18)
    backend.arm.data.time = 93.0  # jump the clock past the ramp; the string pulls the weight up
    loop.run(duration_s=3.0, lockstep=True)
    truth = backend.ground_truth()
    distance = np.linalg.norm(np.subtract(truth["weight_position_m"], truth["tip_position_m"]))
    assert truth["string_length_m"] == pytest.approx(0.18) and distance < 0.18 + 0.03 + 0.005


def test_the_hand_grabs_imposes_its_rhythm_and_lets_go(direct_data):
    loop, backend = scenario_loop(direct_data, "handshake")
    held, tip_x = [], []

    def watch(cycle):
        truth = backend.ground_truth()
        held.append(truth["hand_holding"])
        tip_x.append(truth["tip_position_m"][0])

    loop.run(duration_s=45.0, lockstep=True, on_cycle=watch)
    held, tip_x = np.array(held), np.array(tip_x)
    assert not held[:990].any() and held[1010:3990].all() and not held[4010:].any()
    assert dominant_frequency(tip_x[1500:4000], 100.0) == pytest.approx(0.3, abs=0.05)  # the imposed 0.3 Hz
    assert backend.ground_truth()["dislocations"] == 0


def test_lockstep_scenarios_reproduce_bit_for_bit(direct_data):
    runs = []
    for _ in range(2):
        loop, backend = scenario_loop(direct_data, "post-bottle")
        xs = []
        loop.run(duration_s=3.0, lockstep=True, on_cycle=lambda c: xs.append(c.measurement.x.copy()))
        runs.append(np.array(xs))
    assert np.array_equal(runs[0], runs[1])


def _states(path):
    return {round(m["time"], 6): m for topic, _, m in read_messages(path) if topic.endswith("/state")}


def test_a_resumed_run_matches_the_recorded_one(tmp_path):
    recorded, resumed = tmp_path / "a.mcap", tmp_path / "b.mcap"
    run = MYOD + ["run", "--backend", "sim", "--lockstep", "--no-zenoh"]
    first = subprocess.run(run + ["--scenario", "pendulum", "--duration", "6", "--seed", "3", "--record",
                                  str(recorded)], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert first.returncode == 0, first.stderr
    # No --config: the recording's own config (scenario, seed, kappa) is used.
    second = subprocess.run(MYOD + ["run", "--resume", str(recorded), "--at", "3.5", "--lockstep", "--duration", "2",
                                    "--no-zenoh", "--record", str(resumed)],
                            capture_output=True, text=True, timeout=300, cwd=REPO)
    assert second.returncode == 0, second.stderr
    assert "resumed from the snapshot at t = 3.00 s (controller and robot)" in second.stderr
    a, b = _states(recorded), _states(resumed)
    overlap = [t for t in sorted(b) if 3.0 < t <= 5.0]  # before the resumed run's own shutdown ramp
    assert len(overlap) == 200
    assert all(a[t]["x"] == b[t]["x"] and a[t]["y"] == b[t]["y"] for t in overlap)


@pytest.mark.realtime
def test_resume_errors_are_clear(tmp_path):
    recorded = tmp_path / "short.mcap"
    subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--no-zenoh", "--duration", "0.5",
                           "--record", str(recorded)], capture_output=True, timeout=300, cwd=REPO, check=True)
    late = subprocess.run(MYOD + ["run", "--resume", str(recorded), "--at", "-1", "--lockstep", "--duration", "1",
                                  "--no-zenoh"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert late.returncode == 2 and "no controller snapshot at or before t = -1 s" in late.stderr
    alone = subprocess.run(MYOD + ["run", "--at", "3", "--duration", "1", "--no-zenoh"], capture_output=True,
                           text=True, timeout=300, cwd=REPO)
    assert alone.returncode == 2 and "only with --resume" in alone.stderr


@pytest.mark.slow
def test_the_behaviour_report_runs_records_and_tabulates(tmp_path):
    """tools/experiments.py end to end on one short scenario: it and its control recorded, a table row
    each, a verdict that compares them, a figure."""
    table, figures = tmp_path / "table.md", tmp_path / "figures"
    proc = subprocess.run([sys.executable, "tools/experiments.py", "--scenarios", "stop-release", "--seeds", "1",
                           "--out", str(tmp_path / "runs"), "--table", str(table), "--figures", str(figures)],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    verdicts, measured = table.read_text().split("## Measures")
    for name in ("stop-release", "stop-release-not-held"):
        row = next(line for line in measured.splitlines() if line.startswith(f"| {name} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[1]) < 10  # the controller found a motion within seconds of C = 0
        assert cells[6] == "0" and cells[7] == "0"  # no dislocation, no safety trip
        assert (tmp_path / "runs" / f"{name}-s0.mcap").stat().st_size > 100_000
    verdict = next(line for line in verdicts.splitlines() if line.startswith("| stop-release | a new mode after"))
    assert re.search(r"pattern change [\d.]+ vs [\d.]+.*\| (reproduced|not reproduced) \| [01] of 1 seeds changed "
                     r"by 0.1 more than any control seed", verdict), verdict
    assert (figures / "stop-release.png").stat().st_size > 10_000
    assert not (figures / "stop-release-not-held.png").exists()  # figures of the claims, not of the controls


def test_the_report_counts_a_safety_trip_and_runs_a_soak_with_settings(tmp_path):
    """--set and --duration reach every run: on a loose calibration (+-40 mm) the free arm trips
    SAFE_HOLD within seconds ("3 tendons slack at once"), and the table says when."""
    table = tmp_path / "table.md"
    loose = ["--set", "backend.options.motor_half_range_m=0.04", "--set", "backend.options.two_joint_half_range_m=0.04"]
    proc = subprocess.run([sys.executable, "tools/experiments.py", "--scenarios", "free", "--seeds", "1",
                           "--duration", "8", *loose, "--out", str(tmp_path / "runs"), "--table", str(table)],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    text = table.read_text()
    assert "Controller: backend.options.motor_half_range_m=0.04, backend.options.two_joint_half_range_m=0.04" in text
    row = next(line for line in text.split("## Measures")[1].splitlines() if line.startswith("| free |"))
    trips = [c.strip() for c in row.strip("|").split("|")][7]
    assert re.fullmatch(r"1 \([2-7]\.\d\)", trips), row  # tripped once, seconds in, before the end
    states = [m["message"] for topic, _, m in read_messages(tmp_path / "runs" / "free-s0.mcap")
              if topic.endswith("/events") and m["kind"] == "state"]
    assert any("slack at once" in s for s in states), states
    # As many runs at once as cores (the default --jobs): each records in its own daemon, not in a process
    # of its own that would take a core from the other run.
    effective = yaml.safe_load(read_attachments(tmp_path / "runs" / "free-s0.mcap")["config.yaml"])
    assert effective["process"]["recording_process"] == "never"


def test_the_report_gives_a_recording_its_own_process_only_where_a_core_is_free():
    where = _experiments_module().recording_process_for
    assert where(2, cores=2) == "never" and where(1, cores=2) == "lockstep"
    assert where(4, cores=8) == "lockstep" and where(5, cores=8) == "never"


def _experiments_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("experiments", REPO / "tools" / "experiments.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("follows, slope", [(True, 1.0), (False, 0.0)])
def test_the_string_sweep_says_whether_the_mode_follows_the_string(tmp_path, follows, slope):
    """Known answers for the sweep's verdict: a mode at each pendulum's own frequency (locked) has slope
    1 and locks at every length; a mode at one frequency whatever the string has slope 0."""
    experiments = _experiments_module()
    files = experiments.string_sweep_files(tmp_path)
    rows = []
    for path in files:
        f0 = pendulum_frequency(path)
        for seed in range(3):
            rows.append({"scenario": path, "seed": seed, "pendulum_hz": f0, "long_hz": f0 if follows else 0.9,
                         "long_near": 0.9, "long_locked_s": 50.0 if follows else 0.0, "slack_fraction": 0.0})
    lines, verdict = experiments.sweep_table(rows)
    assert f"moves by {slope:.2f} Hz per Hz" in verdict
    assert f"locks to the pendulum at {5 if follows else 0} of 5 string lengths" in verdict
    assert "| 3 cm (weight held at the hand) | 1.94 |" in lines and len(lines.splitlines()) == 2 + 6


def pendulum_frequency(path: str) -> float:
    from sim_backend.scenarios import Pendulum

    return Pendulum.model_validate(load_scenario(path).load).frequency_hz()
