"""The two test tiers, and the checks that keep every test in the right one (docs/testing.md).

- **fast** (the README's command, ``-m "not slow"``): no wall clock. Unit tests, lockstep runs,
  in-process buses, the TUI under Pilot, recordings. Safe to run in parallel and on a busy machine.
- **slow**: a test that takes more than about 10 s, or that needs the wall clock.
- **realtime** (implies slow): processes talking in real time, or a loop run in real time. On a busy
  machine these may see the daemon trip safely, and then check that it was the right trip.

A test in the wrong tier fails, saying which mark it needs: one that is not ``realtime`` may not start
a real-time ``myod`` command or run a control loop on the wall clock (a ``VirtualClock`` is fine); one
that is not ``slow`` may not use more than ``FAST_CPU_S`` of CPU (its own and its children's: CPU time,
unlike wall time, does not grow with the machine's load).
"""

from __future__ import annotations

import os
import resource
import subprocess
import time

import pytest

# myod commands that never look at the wall clock (everything else talks to a robot in real time,
# unless it runs with --lockstep).
WITHOUT_WALL_CLOCK = {"check-config", "analyze", "dbc", "render", "explore", "--help", "--version"}  # explore: lockstep only
FAST_CPU_S = 20.0


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "slow: more than about 10 s, or real time: not in the README's command")
    config.addinivalue_line("markers", "realtime: needs the wall clock (processes in real time); implies slow")


_timing_trips: dict[str, str] = {}


def note_timing_trip(text: str) -> None:
    """Record that the running test saw the daemon trip on timing (reported at the end of the run)."""
    test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" ", 1)[0]
    line = next((line for line in text.splitlines() if "SAFE_HOLD" in line or "FAULT" in line), text)
    _timing_trips.setdefault(test, line.strip()[:160])


def pytest_terminal_summary(terminalreporter) -> None:
    if _timing_trips:
        terminalreporter.section("real-time tests that saw a timing trip (a busy machine; accepted, checked)")
        for test, line in _timing_trips.items():
            terminalreporter.write_line(f"{test}: {line}")


def pytest_collection_modifyitems(items) -> None:
    for item in items:
        if item.get_closest_marker("realtime") and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)


def myod_subcommand(args) -> str | None:
    """The subcommand of a ``python -m myod.cli ...`` command line, or None for other programs."""
    args = [str(a) for a in args] if isinstance(args, (list, tuple)) else str(args).split()
    if "myod.cli" not in args:
        return None
    rest = args[args.index("myod.cli") + 1:]
    while rest and rest[0].startswith("--log-level"):
        rest = rest[1:] if "=" in rest[0] else rest[2:]
    return rest[0] if rest else "--help"


def needs_wall_clock(args) -> bool:
    command = myod_subcommand(args)
    listed = [str(a) for a in args] if isinstance(args, (list, tuple)) else str(args).split()
    return command is not None and command not in WITHOUT_WALL_CLOCK and "--lockstep" not in listed


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


@pytest.fixture(autouse=True)
def _kept_in_its_tier(request, monkeypatch):
    node = request.node
    if not node.get_closest_marker("realtime"):
        original_popen = subprocess.Popen

        class WithoutWallClock(original_popen):
            def __init__(self, args, *more, **options):
                if needs_wall_clock(args):
                    pytest.fail(f"this test starts `myod {myod_subcommand(args)}` in real time: mark it "
                                "@pytest.mark.realtime (tests/tiers.py)", pytrace=False)
                super().__init__(args, *more, **options)

        monkeypatch.setattr(subprocess, "Popen", WithoutWallClock)
        from myod.control.loop import ControlLoop

        original_run = ControlLoop.run

        def run_without_wall_clock(self, *args, lockstep: bool = False, **options):
            if not lockstep and self.clock is time.monotonic:  # a virtual clock is no wall clock
                pytest.fail("this test runs a control loop in real time: mark it @pytest.mark.realtime "
                            "(tests/tiers.py)", pytrace=False)
            return original_run(self, *args, lockstep=lockstep, **options)

        monkeypatch.setattr(ControlLoop, "run", run_without_wall_clock)
    cpu_before = time.process_time() + _children_cpu_s()
    yield
    used = time.process_time() + _children_cpu_s() - cpu_before
    # Under mutmut the code runs through its trampolines (and, collecting stats, a stack walk per call):
    # slower by a factor that says nothing about the test's tier, and a mutant "killed" by this check
    # would be killed by no behaviour.
    under_mutmut = bool(os.environ.get("MUTANT_UNDER_TEST"))
    if used > FAST_CPU_S and not node.get_closest_marker("slow") and not under_mutmut:
        pytest.fail(f"this test used {used:.0f} s of CPU (the fast tier's tests take at most about 10 s): "
                    "mark it @pytest.mark.slow (tests/tiers.py)", pytrace=False)
