"""``myod calibrate`` against the virtual arm's known answer (``sim_backend.truth``, computed from its
physics directly), with both board profiles, in one process and as two processes.

The virtual arm's encoders count from a seeded zero up to 8 mm away from the neutral rest length, and the
config's calibration is deliberately wrong (its centres up to 6 mm off that, its ranges asymmetric), so
neither a calibration that keeps the config's numbers nor one that returns the encoder zero can pass.
"""

from __future__ import annotations

import ast
import copy
import os
import signal
import subprocess

import numpy as np
import pytest
import yaml

from conftest import MYOD, REPO, Output, not_about_timing, summary_of, tripped_by_load
from myod.bringup.calibrate import Limits
from myod.config import parse_config, read_calibration_file
from sim_backend.truth import guided_travel, true_calibration
from test_can_processes import virtual_robot

TRAVEL_M = 0.02
SPREAD_M = 0.008
STAND_S = 40.0


def with_encoder_spread(data: dict, stand_s: float = STAND_S) -> dict:
    """The virtual arm of ``data`` with encoders zeroed anywhere and (for calibrating) on its stand."""
    data = copy.deepcopy(data)
    data["backend"]["options"].update(encoder_zero_spread_m=SPREAD_M, stand_s=stand_s)
    data["zenoh"] = {"enabled": False}
    return data


def wrong_calibration(data: dict, seed: int = 3, spring_max_m: float = 0.05) -> dict:
    """Every muscle's calibration wrong: the centre up to 6 mm from the encoder zero, the range -20 .. +10 mm
    (the spring's full scale ``spring_max_m`` is the sensor's, known)."""
    data = copy.deepcopy({k: v for k, v in data.items() if not k.startswith("x-")})
    data.pop("calibration_file", None)
    rng = np.random.default_rng(seed)
    for muscle in data["muscles"]:
        centre = float(rng.uniform(-0.006, 0.006))
        muscle["calibration"] = {"length_min_m": centre - 0.02, "length_max_m": centre + 0.01,
                                 "spring_max_m": spring_max_m}
    return data


def miscalibrate(config: dict) -> None:
    """In place: ``wrong_calibration``, for ``virtual_robot``'s edit."""
    wrong = wrong_calibration(config)
    config.clear()
    config.update(wrong)


def using_file(data: dict, name: str) -> dict:
    """``data`` with the muscles' calibration taken from the calibration file ``name`` only."""
    data = copy.deepcopy(data)
    for muscle in data["muscles"]:
        muscle.pop("calibration", None)
    data["calibration_file"] = name
    data["backend"]["options"].pop("stand_s", None)
    return data


def write(path, data: dict):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def known_answer(sim_data: dict) -> dict[str, dict[str, float]]:
    config = parse_config(sim_data)
    limits = Limits.from_config(config, TRAVEL_M)
    truth = true_calibration(config, limits.low_s, limits.high_s, TRAVEL_M)
    for values in truth.values():
        values["half_range_m"] = max(min(values["reach_out_m"], values["reach_in_m"], TRAVEL_M),
                                     limits.min_half_range_m)
    return truth


def check_against_truth(written, summary: dict, truth: dict, wrong: dict, known: tuple[str, ...] = ()) -> None:
    """Zero and half range within 5 % of the true half range for every muscle; each measured reach within
    5 % (or 0.5 mm, five quanta of the spring sensor: the near-slack biarticular
    pays out about 1 mm) of its true value; and the wrong config was wrong."""
    found = read_calibration_file(written)
    assert sorted(found) == sorted(truth)
    reaches = {what: ast.literal_eval(summary[what]) for what in ("pays_out_mm", "shortens_mm")}
    errors = []
    for name, true in truth.items():
        c = found[name]
        zero, half = 0.5 * (c.length_min_m + c.length_max_m), 0.5 * (c.length_max_m - c.length_min_m)
        if abs(zero - true["zero_m"]) > 0.05 * true["half_range_m"]:
            errors.append(f"{name} zero {zero * 1000:+.2f} mm, true {true['zero_m'] * 1000:+.2f}")
        if abs(half - true["half_range_m"]) > 0.05 * true["half_range_m"]:
            errors.append(f"{name} half range {half * 1000:.2f} mm, true {true['half_range_m'] * 1000:.2f}")
        for what, key in (("pays_out_mm", "reach_out_m"), ("shortens_mm", "reach_in_m")):
            if abs(reaches[what][name] / 1000 - true[key]) > max(0.05 * true[key], 0.0005):
                errors.append(f"{name} {what} {reaches[what][name]:.2f}, true {true[key] * 1000:.2f}")
    assert [e for e in errors if not e.startswith(known)] == [], errors
    off = [abs(0.5 * (m["calibration"]["length_min_m"] + m["calibration"]["length_max_m"]) - truth[m["name"]]["zero_m"])
           for m in wrong["muscles"]]
    assert max(off) > 0.005  # the test is not vacuous: the config's zeros were far off


@pytest.mark.slow
@pytest.mark.parametrize("config_name", ["sim.yaml", "motorboard-sim.yaml"], ids=["myod-profile", "motor-board"])
def test_calibrate_finds_the_true_zero_and_range_and_the_arm_then_runs_60_s(tmp_path, config_name):
    sim_data = with_encoder_spread(yaml.safe_load((REPO / "configs" / config_name).read_text()))
    wrong = wrong_calibration(sim_data)
    config = write(tmp_path / "arm.yaml", wrong)
    proc = subprocess.run(MYOD + ["calibrate", "--config", str(config), "--write", str(tmp_path / "arm.cal.yaml"),
                                  "--stand-until", str(STAND_S), "--lockstep"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = summary_of(proc.stdout)
    assert summary["complete"] == "True"
    check_against_truth(tmp_path / "arm.cal.yaml", summary, known_answer(sim_data), wrong)
    assert "calibration_file: arm.cal.yaml" in proc.stdout  # how to use it
    assert "--ranges guided" not in proc.stdout  # springs soft enough for the alone rule: no such hint

    calibrated = write(tmp_path / "calibrated.yaml", using_file(wrong, "arm.cal.yaml"))
    run = subprocess.run(MYOD + ["run", "--config", str(calibrated), "--duration", "60", "--lockstep", "--no-zenoh"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    figures = summary_of(run.stdout)
    assert figures["dislocations"] == "0"
    assert figures["state"] == "SAFE_HOLD (shutdown)", run.stderr[-3000:]  # no trip in the 60 s
    assert float(figures["motion_amplitude_x"]) > 0.1  # and the arm did move


@pytest.mark.slow
def test_guided_calibration_finds_the_travel_the_myoarm_geometry_gives_and_the_arm_then_runs_60_s(tmp_path):
    """The MyoMuscle arm's stiff tendons: moved alone, none shows the arm's travel (docs/virtual-arm.md).
    Followed at pretension while the virtual hand raises the arm 20 degrees every way and bends the elbow
    45, each motor's excursion is its path's change over those poses, which the model's geometry gives
    (``guided_travel``); the half ranges follow the rule, and DEP then runs on them at the shipped kappa."""
    travel, stand_s = 0.04, 60.0  # eleven zeros, each a few seconds: off the stand at 60 s
    sim_data = with_encoder_spread(yaml.safe_load((REPO / "configs" / "sim-myoarm.yaml").read_text()), stand_s)
    sim_data["backend"]["options"]["guide"] = {}
    config = parse_config(sim_data)
    wrong = wrong_calibration(sim_data, spring_max_m=config.backend_options().spring_max_m)
    path = write(tmp_path / "arm.yaml", wrong)
    guide = config.backend_options().guide  # taken 8 s after the stand, held 4 s; then the moves
    moved_by = stand_s + guide.after_stand_s + guide.hold_s + guide.moving_s  # then held still for let_go_s
    proc = subprocess.run(MYOD + ["calibrate", "--config", str(path), "--write", str(tmp_path / "arm.cal.yaml"),
                                  "--ranges", "guided", "--travel", str(travel), "--stand-until", str(stand_s),
                                  "--guided-until", str(moved_by + 2), "--lockstep"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = summary_of(proc.stdout)
    assert summary["complete"] == "True"
    truth, least = guided_travel(config, travel), Limits.from_config(config, travel).min_half_range_m
    for values in truth.values():
        values["half_range_m"] = max(min(values["reach_out_m"], values["reach_in_m"]), least)
    assert 20e-3 < truth["shoulder_front"]["reach_out_m"] < truth["shoulder_front"]["reach_in_m"] < 30e-3
    assert truth["biceps"]["reach_out_m"] < 5e-3  # the elbow is straight when the arm hangs: its floor
    check_against_truth(tmp_path / "arm.cal.yaml", summary, truth, wrong)

    calibrated = using_file(wrong, "arm.cal.yaml")
    calibrated["backend"]["options"].pop("guide")
    run = subprocess.run(MYOD + ["run", "--config", str(write(tmp_path / "calibrated.yaml", calibrated)),
                                 "--duration", "60", "--lockstep", "--no-zenoh"], capture_output=True, text=True, timeout=600)
    figures = summary_of(run.stdout)
    assert figures["dislocations"] == "0"
    assert figures["state"] == "SAFE_HOLD (shutdown)", run.stderr[-3000:]  # no trip in the 60 s
    assert float(figures["motion_amplitude_x"]) > 0.1  # and the arm did move


def farthest_off(wrong: dict, truth: dict, n: int = 2) -> list[str]:
    """The ``n`` muscles whose calibration in ``wrong`` is farthest from the true zero."""
    off = {m["name"]: abs(0.5 * (m["calibration"]["length_min_m"] + m["calibration"]["length_max_m"])
                          - truth[m["name"]]["zero_m"]) for m in wrong["muscles"]}
    return sorted(off, key=off.get, reverse=True)[:n]


def true_entry(truth: dict) -> dict:
    """A muscle's calibration entry from its known answer."""
    zero, half = float(truth["zero_m"]), float(truth["half_range_m"])
    return {"length_min_m": zero - half, "length_max_m": zero + half, "spring_max_m": 0.05}


@pytest.mark.parametrize("sim_config, run_config", [("sim.yaml", "sim-tcp.yaml"),
                                                   ("motorboard-sim.yaml", "motorboard-tcp.yaml")],
                         ids=["myod-profile", "motor-board"])
@pytest.mark.realtime
def test_calibrate_two_muscles_over_two_processes_then_run(tmp_path, sim_config, run_config):
    """As an operator does it: answer the prompts, taking the arm off its stand in between (SIGUSR1 to
    `myod sim`), for the two muscles whose calibration is farthest off (the lockstep test above does all
    eleven); then run on the result. On a busy machine the real-time loop may trip on its timing: then
    the calibration must say so and write nothing."""
    sim_data = with_encoder_spread(yaml.safe_load((REPO / "configs" / sim_config).read_text()), stand_s=0.0)
    sim_path = write(tmp_path / "virtual-arm.yaml", sim_data)
    truth = known_answer(sim_data)
    sim_output: list[str] = []
    sim_process: list[subprocess.Popen] = []
    def edit(config: dict) -> None:
        miscalibrate(config)
        not_about_timing(config)  # this test is about calibrating, not the timing trips

    with virtual_robot(tmp_path, str(sim_path), run_config, ("--stand", "3600"), edit=edit,
                       sim_output=sim_output, sim_process=sim_process) as (path, _):
        wrong = yaml.safe_load(path.read_text())
        chosen = farthest_off(wrong, truth)
        for muscle in (m for m in wrong["muscles"] if m["name"] in chosen):  # not vacuous: far off before
            centre = 0.5 * (muscle["calibration"]["length_min_m"] + muscle["calibration"]["length_max_m"])
            assert abs(centre - truth[muscle["name"]]["zero_m"]) > 0.004, muscle
        proc = subprocess.Popen(MYOD + ["calibrate", "--config", str(path), "--write", str(tmp_path / "arm.cal.yaml"),
                                        "--muscles", ",".join(chosen)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        prompts = Output(proc, proc.stdout)
        try:
            assert prompts.wait_for("Put the arm on its stand", 60)
            proc.stdin.write(b"\n")
            proc.stdin.flush()
            if prompts.wait_for("Take the arm off its stand", 300):
                sim_process[0].send_signal(signal.SIGUSR1)
                proc.stdin.write(b"\n")
                proc.stdin.flush()
            out = prompts.finish(timeout=600)
        finally:
            proc.kill()
        err = proc.stderr.read().decode()
        if tripped_by_load(err, boards_in_another_process=True) and proc.returncode != 0:
            assert "calibration incomplete (SAFE_HOLD:" in err and "not written" in err, err[-3000:]
            assert not (tmp_path / "arm.cal.yaml").exists() and summary_of(out)["complete"] == "False"
            return
        assert proc.returncode == 0, out[-3000:] + err[-3000:]
        summary = summary_of(out)
        calibrated = copy.deepcopy(wrong)
        for muscle in calibrated["muscles"]:
            if muscle["name"] in chosen:
                del muscle["calibration"]
            else:
                muscle["calibration"] = true_entry(truth[muscle["name"]])
        calibrated["calibration_file"] = "arm.cal.yaml"
        write(tmp_path / "calibrated.yaml", calibrated)
        run = subprocess.run(MYOD + ["run", "--config", str(tmp_path / "calibrated.yaml"), "--duration", "10",
                                     "--no-zenoh"], capture_output=True, text=True, timeout=300)
    # The zeros, found on the stand where the pose cannot move, are each muscle's own; the ranges depend
    # on where the others hold (here at their wrong zeros), so they are checked by the lockstep test.
    found = read_calibration_file(tmp_path / "arm.cal.yaml")
    assert sorted(found) == sorted(chosen) and summary["complete"] == "True"
    for name in chosen:
        zero = 0.5 * (found[name].length_min_m + found[name].length_max_m)
        assert abs(zero - truth[name]["zero_m"]) <= 0.05 * truth[name]["half_range_m"], (name, zero, truth[name])
    assert run.returncode == 0, run.stderr[-3000:]
    state = summary_of(run.stdout)["state"]
    assert state == "SAFE_HOLD (shutdown)" or tripped_by_load(state, boards_in_another_process=True), \
        run.stderr[-3000:]
    assert summary_of(sim_output[0])["dislocations"] == "0"


def test_ctrl_c_ramps_to_hold_and_writes_nothing(tmp_path):
    sim_data = with_encoder_spread(yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()), stand_s=1000.0)
    config = write(tmp_path / "arm.yaml", wrong_calibration(sim_data))
    proc = subprocess.Popen(MYOD + ["calibrate", "--config", str(config), "--write", str(tmp_path / "arm.cal.yaml"),
                                    "--stand-until", "1000", "--lockstep"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    while len([line for line in lines if "zero at" in line]) < 2:  # two zeros found, the third being sought
        line = proc.stdout.readline()
        assert line, proc.stderr.read()[-3000:]
        lines.append(line)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "calibration incomplete (stopped by the operator)" in err
    assert "SAFE_HOLD: shutdown" in err  # the ramp to hold ran
    assert not (tmp_path / "arm.cal.yaml").exists()
    assert summary_of(out)["complete"] == "False"


def test_calibrate_refuses_what_it_cannot_do(tmp_path):
    config = write(tmp_path / "arm.yaml", with_encoder_spread(yaml.safe_load((REPO / "configs" / "sim.yaml").read_text())))

    def calibrate(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(MYOD + ["calibrate", "--config", str(config), "--write", str(tmp_path / "c.yaml"),
                                      "--lockstep", *args],
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)

    assert "--muscles: not connected muscles: bicep" in calibrate("--muscles", "bicep", "--stand-until", "9").stderr
    assert "--travel: 0.002 to 0.2 m" in calibrate("--travel", "1", "--stand-until", "9").stderr
    assert "standard input is closed" in calibrate().stderr  # nobody to answer, no --stand-until
    assert not (tmp_path / "c.yaml").exists()


@pytest.mark.slow
def test_a_reach_that_ended_at_the_travel_limit_is_flagged_and_one_that_did_not_is_not(tmp_path):
    """Known answer: the biceps pays out about 6 mm to the release level, and shortened alone it reaches the
    travel before the tension limit; its half range is the 6 mm. With --travel 0.002 the paying out stops
    at the travel limit and the row says so; with the default travel (20 mm) the paying out ends at the
    tension it sought, and the shortening cut at 20 mm sets nothing: nothing flagged."""
    truth = known_answer(yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()))["biceps"]
    assert 0.002 < truth["reach_out_m"] < truth["reach_in_m"] and truth["reach_out_m"] < TRAVEL_M
    said = {}
    for travel in ("0.002", str(TRAVEL_M)):
        proc = subprocess.run(MYOD + ["calibrate", "--config", str(REPO / "configs" / "sim.yaml"), "--muscles", "biceps",
                                      "--travel", travel, "--write", str(tmp_path / f"{travel}.cal.yaml"),
                                      "--stand-until", str(STAND_S), "--lockstep"], capture_output=True, text=True,
                              timeout=600, env={**os.environ, "COLUMNS": "250"})
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        said[travel] = proc.stdout
    assert "travel limit" in said["0.002"]  # (the table wraps the note's words)
    assert "travel limit" not in said[str(TRAVEL_M)]
