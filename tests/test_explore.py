"""myod explore's measures on synthetic data with a known answer (a line, a circle, noise, a loop whose
critical gain is known), then the command on the virtual arm."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from myod.analysis import explore
from conftest import REPO

SWEEP = np.round(np.arange(0.8, 1.31, 0.02), 3)


def _row(kappa: float, seed: int = 0, **changes) -> dict:
    row = {"kappa": kappa, "tau": 40.0, "seed": seed, "amplitude": 0.1, "trips": 0, "dislocations": 0,
           "slack_share": 0.0}
    return row | changes


def test_modes_count_the_directions_a_motion_takes():
    t = np.arange(4000) / 100
    line = np.outer(np.sin(2 * np.pi * 0.5 * t), [0.6, 0.8, 0.0])
    circle = np.stack([np.cos(2 * np.pi * 0.5 * t), np.sin(2 * np.pi * 0.5 * t), 0 * t], axis=1)
    noise = np.random.default_rng(0).normal(0, 0.01, (4000, 6))
    assert explore.modes(line) == pytest.approx(1.0, abs=1e-6)
    assert explore.modes(circle) == pytest.approx(2.0, abs=0.01)
    assert explore.modes(noise) == pytest.approx(6.0, abs=0.1)
    assert explore.modes(np.zeros((100, 3))) == 0.0


def test_a_run_of_a_known_rhythm_is_measured_as_that_rhythm():
    t = np.arange(6000) / 100
    x = 0.2 * np.stack([np.cos(2 * np.pi * 0.7 * t), np.sin(2 * np.pi * 0.7 * t)], axis=1)
    s = np.zeros_like(x)
    s[:60, 0] = -0.3  # slack in the first 1 % of the cycles
    states = ["INIT"] + ["RUNNING"] * 2000 + ["SAFE_HOLD"] * 10 + ["RUNNING"] * 3989
    row = explore.behaviour(x, s, states, 100.0, alpha=0.3, dislocations=0)
    assert row.amplitude == pytest.approx(0.2 / math.sqrt(2), rel=0.01)
    assert row.dominant_hz == pytest.approx(0.7, abs=0.05) and row.peak_share > 0.9
    assert row.modes == pytest.approx(2.0, abs=0.05)
    assert row.slack_share == pytest.approx(0.01) and row.trips == 1


@pytest.mark.parametrize("critical", [0.5, 1.0, 2.0])
def test_the_onset_is_found_where_the_synthetic_loops_critical_gain_is(critical):
    gains = SWEEP * critical
    for seed in range(3):
        amplitudes = [explore.amplitude(explore.synthetic_loop(g, 4000, critical=critical, seed=seed)[2000:])
                      for g in gains]
        # resolution: one step of the sweep (0.02 of the critical gain)
        assert explore.critical_gain(list(gains), amplitudes) == pytest.approx(critical, rel=0.02)


def test_the_onset_lies_where_the_amplitude_crosses_four_times_the_floor_in_log_steps():
    # floor 0.001, threshold 0.004: halfway (in log) between 0.002 at 3 and 0.008 at 4
    assert explore.critical_gain([5, 1, 2, 3, 4], [0.1, 0.001, 0.0012, 0.002, 0.008]) == pytest.approx(3.5)
    assert explore.critical_gain([1, 2, 3], [0.01, 0.01, 0.5], floor=0.01) == pytest.approx(2 + math.log(4) / math.log(50))


def test_no_onset_in_a_sweep_that_never_moves_or_always_moves():
    still = [explore.amplitude(explore.synthetic_loop(g, 3000)[1500:]) for g in (0.5, 0.6, 0.7, 0.8)]
    moving = [explore.amplitude(explore.synthetic_loop(g, 3000)[1500:]) for g in (1.1, 1.2, 1.3)]
    assert explore.critical_gain([0.5, 0.6, 0.7, 0.8], still) is None
    assert explore.critical_gain([1.1, 1.2, 1.3], moving, floor=0.001) is None
    # a burst that dies down again before the end is not the onset
    assert explore.critical_gain([1, 2, 3, 4], [0.001, 0.05, 0.001, 0.001]) is None


def test_the_calm_range_ends_before_the_first_kappa_where_a_seed_trips_or_goes_slack():
    rows = [_row(k, s) for k in (0.05, 0.1, 0.2, 0.3, 0.4) for s in (0, 1)]
    assert explore.calm_range(rows, 0.08) == (0.1, 0.4)
    rows[7] = _row(0.3, 1, slack_share=0.2)
    assert explore.calm_range(rows, 0.08) == (0.1, 0.2)
    rows[3] = _row(0.1, 1, trips=1)
    assert explore.calm_range(rows, 0.08) is None
    assert explore.calm_range(rows, None) is None


def test_a_run_that_tripped_is_left_out_of_kappa_c():
    """Held at pretension, a tripped run's second half is still: counted, it would read as an arm that
    stopped moving by itself and put the onset after it."""
    amplitudes = {0.1: 0.001, 0.2: 0.001, 0.3: 0.05, 0.4: 0.06, 0.5: 0.001, 0.6: 0.07}
    rows = [_row(k, amplitude=a, trips=int(k == 0.5)) for k, a in amplitudes.items()]
    (entry,) = explore.summarise(rows)["by_tau"]
    assert 0.2 < entry["kappa_c"] < 0.3
    assert entry["calm_range"] == (0.3, 0.4)  # ... but the trip ends the calm range


def test_seeds_spread_is_their_range_over_their_mean():
    assert explore.spread([0.09, 0.1, 0.11]) == pytest.approx(0.2)


def _explore(tmp_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "myod.cli", "--log-level", "warning", "explore", "--out", str(tmp_path),
                           *args], capture_output=True, text=True, timeout=300)


def test_explore_maps_a_small_sweep_into_a_table_and_a_figure(tmp_path):
    proc = _explore(tmp_path, "--backend", "sim", "--kappa", "0.01,0.3", "--seeds", "1", "--duration", "4", "--jobs", "1")
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "explore.json").read_text())
    assert report["schema"] == "myod.explore/1" and report["backend"] == "sim"
    rows = {row["kappa"]: row for row in report["rows"]}
    assert set(rows) == {0.01, 0.3}
    assert rows[0.3]["amplitude"] > 4 * rows[0.01]["amplitude"]  # the arm moves at 0.3, not at 0.01
    assert rows[0.3]["dislocations"] == 0 and rows[0.3]["trips"] == 0
    assert (tmp_path / "explore.png").stat().st_size > 10_000
    assert "tau 40: kappa_c" in proc.stdout


@pytest.mark.parametrize("args, says", [
    (["--kappa", "0.3:0.1:0.01"], "--kappa '0.3:0.1:0.01'"),
    (["--kappa", "abc"], "--kappa 'abc'"),
    (["--kappa", "20"], "--kappa: kappa"),
    (["--tau", "0"], "--tau: tau"),
    (["--seeds", "0"], "--seeds"),
    (["--jobs", "-1"], "--jobs"),
    (["--kappa", "0.01:10:1e-12"], "more than 2000 values"),
    (["--kappa", "0.01:0.5:0.001", "--tau", "1:100:1"], "runs: more than 2000"),
    (["--duration", "nan"], "--duration"),
    (["--backend", "can"], "backend.options.motor_half_range_m: unknown key"),
    (["--config", str(REPO / "configs" / "motorboard-robot.yaml")], "real time only"),
    (["--set", "dep.kapa=0.1"], "did you mean"),
])
def test_explore_refuses_a_bad_sweep_before_running_anything(tmp_path, args, says):
    proc = _explore(tmp_path / "out", *args)
    assert proc.returncode == 2 and says in proc.stderr, proc.stderr
    assert not (tmp_path / "out" / "explore.json").exists()


@pytest.mark.slow
def test_explore_finds_the_same_kappa_c_in_every_seed_and_the_motion_changes_character_there(tmp_path):
    proc = _explore(tmp_path, "--backend", "sim", "--kappa", "0.03:0.1:0.01", "--seeds", "3", "--duration", "40")
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "explore.json").read_text())
    (entry,) = report["by_tau"]
    assert None not in entry["kappa_c_per_seed"] and entry["kappa_c_spread"] <= 0.10
    kappa_c = entry["kappa_c"]
    assert 0.03 < kappa_c < 0.1
    # the still arm's noise is spread over many directions, the motion it finds by itself over few: an
    # independent sign of the same onset (not what detects it)
    below = [r["modes"] for r in report["rows"] if r["kappa"] < kappa_c - 0.01]
    above = [r["modes"] for r in report["rows"] if r["kappa"] > kappa_c + 0.01]
    assert min(below) > 3 and max(above) < 3
    assert all(r["dislocations"] == 0 and r["trips"] == 0 for r in report["rows"])


@pytest.mark.realtime
def test_ctrl_c_stops_a_sweep_soon_and_writes_nothing(tmp_path):
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "myod.cli", "explore", "--backend", "sim", "--out", str(tmp_path),
                             "--seeds", "3", "--duration", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    time.sleep(6)  # the pool is up and working
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)  # the runs under way finish (30 s of lockstep each), no new one
    assert proc.returncode == 0 and "stopped by SIGINT after" in err and "nothing written" in err, err[-2000:]
    assert not (tmp_path / "explore.json").exists()
