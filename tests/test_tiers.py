"""The tier checks of tests/tiers.py, run on small test files of their own in a pytest of their own: a
test in the wrong tier must fail, saying which mark it needs; the right one must pass."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from conftest import REPO

TESTS = '''
import subprocess, sys
import pytest
from conftest import VirtualClock, make_config
from myod.control.loop import ControlLoop
from myod.registry import create_backend

def loop(data, **clock):
    config = make_config(data)
    return ControlLoop(config, create_backend(config), **clock)

def test_wall_clock_loop_unmarked(direct_data):
    loop(direct_data).run(duration_s=0.05)

def test_virtual_clock_loop_unmarked(direct_data):
    clock = VirtualClock()
    loop(direct_data, clock=clock, sleep=clock.sleep).run(duration_s=0.05)

def test_lockstep_loop_unmarked(direct_data):
    loop(direct_data).run(duration_s=0.05, lockstep=True)

def test_myod_run_unmarked():
    subprocess.Popen([sys.executable, "-m", "myod.cli", "run", "--no-zenoh", "--duration", "0.1"]).wait()

def test_myod_check_config_unmarked():
    import myod, pathlib
    config = str(pathlib.Path(myod.__file__).parent.parent / "configs" / "sim.yaml")
    assert subprocess.run([sys.executable, "-m", "myod.cli", "check-config", config]).returncode == 0

@pytest.mark.realtime
def test_wall_clock_loop_marked(direct_data):
    loop(direct_data).run(duration_s=0.05)

def test_cpu_hungry_unmarked():  # the last test: it lowers the fast tier's budget for itself
    import time, tiers
    tiers.FAST_CPU_S = 0.05
    end = time.process_time() + 0.3
    while time.process_time() < end:
        pass
'''


def run_inner(tmp_path, *args: str, **env: str) -> str:
    for name in ("conftest.py", "tiers.py"):
        shutil.copy(REPO / "tests" / name, tmp_path / name)
    (tmp_path / "test_inner.py").write_text(TESTS)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-p", "no:xdist", "-rA",
                           "--rootdir", str(tmp_path), str(tmp_path), *args],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env={**os.environ, "COLUMNS": "300", **env})  # the summary's reasons in full
    return proc.stdout


def test_a_test_in_the_wrong_tier_fails_naming_the_mark_it_needs(tmp_path):
    out = run_inner(tmp_path)
    assert "FAILED test_inner.py::test_wall_clock_loop_unmarked - Failed: this test runs a control loop in real time: " \
           "mark it @pytest.mark.realtime" in out, out
    assert "FAILED test_inner.py::test_myod_run_unmarked - Failed: this test starts `myod run` in real time: mark it " \
           "@pytest.mark.realtime" in out, out
    assert "ERROR test_inner.py::test_cpu_hungry_unmarked - Failed: this test used 0 s of CPU (the fast tier's " \
           "tests take at most about 10 s): mark it @pytest.mark.slow" in out, out
    for right in ("virtual_clock_loop_unmarked", "lockstep_loop_unmarked", "myod_check_config_unmarked",
                  "wall_clock_loop_marked"):
        assert f"PASSED test_inner.py::test_{right}" in out, out


def test_a_realtime_test_is_in_the_slow_tier(tmp_path):
    out = run_inner(tmp_path, "-m", "not slow")
    assert "wall_clock_loop_marked" not in out and "1 deselected" in out, out


def test_the_cpu_budget_is_not_enforced_on_mutated_code(tmp_path):
    """Under mutmut the code runs through its trampolines, slower by a factor that says nothing about a
    test's tier: a mutant the budget failed would count as killed by no behaviour (tools/mutation.py)."""
    out = run_inner(tmp_path, "-k", "cpu_hungry", MUTANT_UNDER_TEST="a_mutant")
    assert "PASSED test_inner.py::test_cpu_hungry_unmarked" in out and "ERROR" not in out, out
