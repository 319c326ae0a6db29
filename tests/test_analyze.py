"""The analysis on a synthetic recording with a known oscillation, and on a real run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from myod.analysis.analyze import Recording, analyze, longest_shaking, slack_fraction, time_until_motion
from myod.interfaces.messages import CONTROLLER, STATE
from myod.interfaces.record import Recorder

MYOD = [sys.executable, "-m", "myod.cli"]


def synthetic(path, f_hz=0.8, seconds=30.0, rate=100.0):
    """Four muscles moving in a 0.8 Hz rotation (a travelling wave), and a C with one complex pair."""
    rec = Recorder(path, "arm", "robot: arm\nsensors: {alpha: 0.3}\n")
    muscles = ["a", "b", "c", "d"]
    rng = np.random.default_rng(0)
    rotation = np.array([[0.9, -0.4, 0, 0], [0.4, 0.9, 0, 0], [0, 0, 0.2, 0], [0, 0, 0, 0.1]])
    turn = 2 * np.pi * f_hz / rate  # L-bar maps one step's velocities to the next: a turn per step
    lbar = 0.9 * np.array([[np.cos(turn), -np.sin(turn), 0, 0], [np.sin(turn), np.cos(turn), 0, 0],
                           [0, 0, 0.3, 0], [0, 0, 0, -0.2]])
    for k in range(int(seconds * rate)):
        t = k / rate
        phase = 2 * np.pi * f_hz * t + np.arange(4) * np.pi / 2
        x = 0.5 * np.sin(phase) + rng.normal(0, 0.02, 4)
        s = 0.2 * np.sin(phase - 0.5)
        y = np.tanh(np.sin(phase - 1.0))
        rec.write("state", STATE, json.dumps({
            "schema": STATE, "seq": k + 1, "time": t, "state": "RUNNING", "muscles": muscles,
            "x": x.tolist(), "y": y.tolist(), "l": x.tolist(), "s": s.tolist()}), t)
        if k % 10 == 0:
            eig, lbar_eig = np.linalg.eigvals(rotation), np.linalg.eigvals(lbar)
            rec.write("controller", CONTROLLER, json.dumps({
                "schema": CONTROLLER, "time": t, "muscles": muscles, "C": rotation.tolist(),
                "eigenvalues": [[e.real, e.imag] for e in eig],
                "lbar_eigenvalues": [[e.real, e.imag] for e in lbar_eig]}), t)
    rec.close()


def test_finds_the_known_frequency_and_the_complex_pair(tmp_path):
    path = tmp_path / "synthetic.mcap"
    synthetic(path)
    summary = analyze(path, tmp_path / "out", show_progress=False)
    assert abs(summary["dominant_frequency_hz"] - 0.8) < 0.05
    assert all(abs(f - 0.8) < 0.25 for f in summary["dominant_frequency_per_window_hz"])
    assert summary["dominant_peak_share"] > 0.8  # one rhythm carries the motion
    assert abs(summary["lbar_rotation_at_end_hz"] - 0.8) < 1e-6
    for name in summary["figures"]:
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {"a_sensor_motor.png", "b_force_motor_lag.png", "c_eigenvalues.png", "d_C_matrices.png",
            "e_dominant_frequency.png"} <= set(summary["figures"])
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["lbar_rotation_at_end_hz"] is not None


@pytest.mark.slow
def test_analyze_a_real_run_from_the_command_line(tmp_path):
    path = tmp_path / "run.mcap"
    run = subprocess.run(MYOD + ["run", "--duration", "12", "--lockstep", "--no-zenoh", "--backend", "sim",
                                 "--record", str(path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    out = tmp_path / "figs"
    proc = subprocess.run(MYOD + ["analyze", str(path), "--out", str(out), "--muscles", "biceps,triceps"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["states"] == 1320 and summary["dislocations"] == 0
    assert "f_orbit_from_above.png" in summary["figures"]
    bad = subprocess.run(MYOD + ["analyze", str(path), "--out", str(out), "--muscles", "wing"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--muscles: unknown wing" in bad.stderr


def recording(x, y=None, s=None, alpha=0.3, rate=100.0):
    """A Recording straight from arrays (no file): what the recording-level measures see."""
    t = np.arange(len(x)) / rate
    zeros = np.zeros_like(x)
    return Recording(t=t, x=x, y=zeros if y is None else y, s=zeros if s is None else s, muscles=["a", "b"],
                     states=["RUNNING"] * len(x), controller_t=np.zeros(0), C=[], eigenvalues=[],
                     tip_t=np.zeros(0), tip=np.zeros((0, 3)), dislocations=0, config={"sensors": {"alpha": alpha}})


def test_shaking_is_measured_only_while_one_fast_rhythm_carries_a_real_swing():
    t = np.arange(6000) / 100.0
    shaking = np.where((t >= 20) & (t < 40), 0.5 * np.sin(2 * np.pi * 0.8 * t), 0.0)
    x = np.stack([shaking, 0.5 * shaking], axis=1)
    assert abs(longest_shaking(recording(x)) - 20.0) <= 5.0  # 20 s of shaking, to a 5 s window
    slow = 0.5 * np.sin(2 * np.pi * 0.1 * t)  # a change of posture, not shaking
    assert longest_shaking(recording(np.stack([slow, slow], axis=1))) == 0.0
    sway = 0.5 * np.sin(2 * np.pi * 0.45 * t)  # a rhythm, but below the shaking band (0.5 Hz)
    assert longest_shaking(recording(np.stack([sway, sway], axis=1))) == 0.0
    noise = np.random.default_rng(0).normal(0, 0.5, (len(t), 2))  # a big swing, but no rhythm
    assert longest_shaking(recording(noise)) == 0.0
    tremor = 0.01 * np.sin(2 * np.pi * 0.8 * t)  # a rhythm too small to be a shaking mode
    assert longest_shaking(recording(np.stack([tremor, tremor], axis=1))) == 0.0


def test_time_until_motion_is_when_the_motors_start_to_swing_and_slack_is_the_share_of_slack_cycles():
    t = np.arange(2000) / 100.0
    y = np.where(t >= 5, np.sin(2 * np.pi * 1.0 * t), 0.0)[:, None] * [1, 1]
    assert abs(time_until_motion(recording(np.zeros((2000, 2)), y=y)) - 5.0) <= 0.5  # half-second steps
    assert time_until_motion(recording(np.zeros((2000, 2)), y=0.01 * y)) is None  # never swings
    s = np.zeros((2000, 2))
    s[:500, 1] = -0.3  # one tendon at zero tension (s = -alpha) for a quarter of the run
    assert slack_fraction(recording(np.zeros((2000, 2)), s=s)) == 0.25
    assert slack_fraction(recording(np.zeros((2000, 2)), s=s + 0.01)) == 0.0  # just taut
