"""The analysis on a synthetic recording with a known oscillation, and on a real run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from myod.analyze import analyze
from myod.messages import CONTROLLER, STATE
from myod.record import Recorder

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
