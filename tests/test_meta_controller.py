"""tools/meta_controller.py: its measure on recordings with a known answer, then the tool itself against a
real daemon over Zenoh (real time)."""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
from test_analyze import recording

spec = importlib.util.spec_from_file_location("meta_controller", REPO / "tools" / "meta_controller.py")
meta = importlib.util.module_from_spec(spec)
spec.loader.exec_module(meta)

ARGS = argparse.Namespace(frequency=0.5)
T = np.arange(7000) / 100.0  # 70 s


def _rec(x: np.ndarray, nudged_until: float | None = None):
    rec = recording(np.stack([x, 0.3 * x], axis=1))
    rec.nudged = (T >= 10) & (T < nudged_until) if nudged_until else np.zeros(len(T), bool)
    return rec


def test_a_rhythm_that_outlasts_the_nudge_by_15_s_is_kept_15_s_and_the_still_control_0():
    noise = np.random.default_rng(0).normal(0, 0.002, len(T))
    rhythm = np.where(T < 40, 0.2 * np.sin(2 * np.pi * 0.5 * T), 0.0) + noise  # nudged to 25 s, kept to 40 s
    row = meta.measure(_rec(rhythm, nudged_until=25), _rec(noise), ARGS)
    assert row["release_s"] == pytest.approx(24.99)
    assert row["own_amplitude"] == pytest.approx(0.2 * np.hypot(1, 0.3) , rel=0.05)  # the principal signal's
    assert row["nudged_kept_s"] == pytest.approx(15.0, abs=2.0)  # to a window of two periods
    assert row["control_kept_s"] == 0.0 and row["kept_longer"]
    assert row["nudged_dislocations"] == 0 and row["nudged_left_running"] == 0


def test_a_rhythm_that_stops_with_the_nudge_is_not_kept():
    noise = np.random.default_rng(1).normal(0, 0.002, len(T))
    imposed_only = np.where(T < 25, 0.2 * np.sin(2 * np.pi * 0.5 * T), 0.0) + noise
    row = meta.measure(_rec(imposed_only, nudged_until=25), _rec(noise), ARGS)
    assert row["nudged_kept_s"] == 0.0 and not row["kept_longer"]


def test_a_recording_without_a_nudged_cycle_is_an_error_not_a_result():
    with pytest.raises(RuntimeError, match="no nudged cycle"):
        meta.measure(_rec(np.zeros(len(T))), _rec(np.zeros(len(T))), ARGS)


@pytest.mark.realtime
def test_the_meta_controller_nudges_a_real_daemon_over_zenoh_and_measures_both_runs(tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "meta_controller.py"), "--seeds", "1", "--out",
                           str(tmp_path), "--on", "4", "--off", "9", "--duration", "16"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads((tmp_path / "results.json").read_text())
    assert row["requests"] >= 15  # every 0.25 s for 5 s, over Zenoh
    assert 8.5 < row["release_s"] < 10.0  # the daemon's own record of the last nudged cycle
    assert row["nudged_dislocations"] == 0 and row["control_dislocations"] == 0
    assert row["nudged_left_running"] == 0 and row["control_left_running"] == 0
    assert "Kept longer than the control in" in proc.stdout
