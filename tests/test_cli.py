"""``myod run`` as a user runs it: lockstep summary, real-time logging, clean stops on signals."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from conftest import summary_of

MYOD = [sys.executable, "-m", "myod.cli"]


def test_lockstep_run_prints_a_summary():
    proc = subprocess.run(MYOD + ["run", "--duration", "20", "--lockstep", "--seed", "3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    figures = summary_of(proc.stdout)
    # 20 s of control, then the shutdown ramp to the safe posture (hold_ramp_s + 0.2 s)
    assert figures["steps"] == "2120" and float(figures["control_time_s"]) == 21.2
    assert figures["state"] == "SAFE_HOLD (shutdown)" and figures["dislocations"] == "0"
    assert float(figures["real_time_factor"]) > 1.0  # much faster than real time
    assert float(figures["tip_motion_std_m"]) > 0.02  # the arm moved
    assert 0.0 <= float(figures["slack_fraction"]) <= 1.0


def test_lockstep_needs_a_duration():
    proc = subprocess.run(MYOD + ["run", "--lockstep"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--lockstep: needs --duration" in proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_real_time_run_logs_each_second_and_stops_cleanly_on_signal(sig):
    proc = subprocess.Popen(MYOD + ["run"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.5)
        assert proc.poll() is None, proc.stderr.read()  # runs until stopped
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert err.count("rate=") >= 1 and "kappa=0.4" in err  # one status line per second, not a live table
    assert f"stopped by {sig.name}" in err and "Traceback" not in err
    assert "ramping to the safe posture" in err
    figures = summary_of(out)
    assert int(figures["steps"]) > 50 and figures["state"] == "SAFE_HOLD (shutdown)"
    assert figures["dislocations"] == "0"


def test_backend_override_runs_the_direct_simulator_and_rejects_unknown_names():
    proc = subprocess.run(MYOD + ["run", "--backend", "sim", "--duration", "2", "--lockstep"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "backend" not in summary_of(proc.stdout)  # no CAN driver health: the arm was called directly
    proc = subprocess.run(MYOD + ["run", "--backend", "nope", "--duration", "1", "--lockstep"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "backend.name: unknown backend 'nope'" in proc.stderr
