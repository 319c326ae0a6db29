#!/usr/bin/env python3
"""Mutation testing of myod's safety-critical code with mutmut: do the tests notice a deliberate bug?

    .venv/bin/pip install -e '.[mutation]'
    .venv/bin/python tools/mutation.py            # run the scope below, print the score and survivors
    .venv/bin/python tools/mutation.py --report   # the score of the last run, without running
    .venv/bin/python tools/mutation.py --survivors   # only what survived, again, after adding tests (the
                                                     # other verdicts are kept)

mutmut (configured in pyproject.toml, ``[tool.mutmut]``) copies the code to ``mutants/``, makes one small
change at a time (a flipped comparison, a changed constant, a removed call) and runs the tests that
execute the changed function. A mutant no test fails on ("survived") is a bug CI would not catch.

The scope is the code a robot's safety depends on, function by function: the watchdog, the supervisor,
the loop's safety paths, the DEP update, live-parameter validation, jog, the CAN driver's checks, the
motor-board profile and its guard, and the emulated boards' own safety (hold, timeouts, E-stop).
Everything else in those files (status reports, bring-up messages, bus-load arithmetic) is left out.
docs/testing.md has the score, the runtime and why each survivor is harmless.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MUTMUT = [sys.executable, "-m", "mutmut"]

# module -> the functions in scope ("Class.method" or "function").
SCOPE: dict[str, list[str]] = {
    "myod.watchdog": ["Watchdog.__init__", "Watchdog.last", "Watchdog.state", "Watchdog.restore",
                      "Watchdog.filter", "Watchdog._tension"],
    "myod.supervisor": ["Supervisor.__init__", "Supervisor.controlling", "Supervisor.holding", "Supervisor._enter",
                        "Supervisor.start", "Supervisor.trip", "Supervisor.fail", "Supervisor.shutdown",
                        "Supervisor.command"],
    "myod.loop": ["ControlLoop.submit", "ControlLoop.submit_params", "ControlLoop.submit_jog",
                  "ControlLoop.apply_params", "ControlLoop._carry_out", "ControlLoop._serve_requests",
                  "ControlLoop._jog", "ControlLoop._answer", "ControlLoop.step", "ControlLoop.restore",
                  "ControlLoop._target", "ControlLoop._invalid", "ControlLoop._check_backend",
                  "ControlLoop._overrun", "ControlLoop.shutdown"],
    "myod.dep": ["_positive", "DEP.__init__", "DEP.kappa", "DEP.tau", "DEP.set_bias", "DEP.reset", "DEP.state",
                 "DEP.restore", "DEP._learn", "DEP._apply", "DEP.step", "DEP._model"],  # not normalised: display only
    "myod.params": ["validate"],
    "myod.jog": ["in_range", "jog_goal", "jog_request", "Jog.__init__", "Jog.__call__"],
    "drivers.can_backend": ["calibration_from_config", "CanBackend.faults", "CanBackend.estop", "CanBackend.read",
                            "CanBackend._await_samples", "CanBackend.write", "CanBackend._on_status",
                            "CanBackend._on_heartbeat", "CanBackend._on_ack", "CanBackend._on_fault"],
    "drivers.protocol": ["Protocol.decode"],
    "drivers.motorboard": ["check_motor_ids", "Mechanics.position_m", "Mechanics.spring_m",
                           "MotorBoardBackend.read", "MotorBoardBackend.write", "MotorBoardBackend._watch_stall",
                           "MotorBoardBackend.faults", "MotorBoardBackend.estop", "MotorBoardBackend.clear_faults",
                           "MotorBoardBackend._drain_one"],
    "drivers.guard": ["Guard.__init__", "Guard.poll", "Guard.run"],
    "sim_backend.boards": ["BoardEmulator._host_seen", "BoardEmulator._on_estop", "BoardEmulator._on_setpoints",
                           "BoardEmulator._on_command", "BoardEmulator._latch", "BoardEmulator._targets",
                           "BoardEmulator.advance"],
}


def patterns() -> list[str]:
    """mutmut's mutant names: ``module.x_function__mutmut_N`` and ``module.xǁClassǁmethod__mutmut_N``."""
    out = []
    for module, functions in SCOPE.items():
        for function in functions:
            cls, _, name = function.rpartition(".")
            out.append(f"{module}.xǁ{cls}ǁ{name}__mutmut_*" if cls else f"{module}.x_{name}__mutmut_*")
    return out


def in_scope(name: str, compiled=re.compile(r"^(?P<module>[\w.]+?)\.(?:xǁ(?P<cls>\w+)ǁ|x_)(?P<fn>\w+?)__mutmut_\d+$")) -> bool:
    match = compiled.match(name)
    if match is None:
        return False
    function = f"{match['cls']}.{match['fn']}" if match["cls"] else match["fn"]
    return function in SCOPE.get(match["module"], [])


def _metas() -> dict[Path, dict]:
    """mutmut's per-file records (``mutants/**/*.meta``): the exit code of each mutant's tests."""
    return {path: json.loads(path.read_text()) for path in (REPO / "mutants").rglob("*.meta")}


def keep_earlier_verdicts(before: dict[Path, dict]) -> None:
    """A named ``mutmut run`` after tests were added re-learns which tests cover what and forgets every
    verdict it does not run again. Tests were only added, so a mutant killed before is still killed:
    put the earlier verdicts back where the new run has none, for functions whose code is unchanged."""
    for path, meta in _metas().items():
        old = before.get(path, {})
        old_codes, old_hashes = old.get("exit_code_by_key", {}), old.get("hash_by_function_name", {})
        codes, hashes = meta["exit_code_by_key"], meta["hash_by_function_name"]
        for name, code in codes.items():
            function = name.rpartition("__mutmut_")[0].rpartition(".")[2]
            if code is None and old_codes.get(name) is not None and old_hashes.get(function) == hashes.get(function):
                codes[name] = old_codes[name]
        path.write_text(json.dumps(meta))


def results() -> dict[str, str]:
    """Every mutant of the last run: name -> status (killed, survived, no tests, timeout, ...)."""
    text = subprocess.run(MUTMUT + ["results", "--all", "true"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout
    found = {}
    for line in text.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep:
            found[name] = status
    return found


def report(elapsed_s: float | None = None) -> int:
    statuses = {name: status for name, status in results().items() if in_scope(name)}
    counts = Counter(statuses.values())
    total = len(statuses)
    if not total:
        print("no mutants in scope: run without --report first", file=sys.stderr)
        return 2
    killed = counts["killed"]
    print(f"mutants in scope: {total}; " + ", ".join(f"{status} {n}" for status, n in counts.most_common()))
    print(f"score: {killed}/{total} killed = {100.0 * killed / total:.1f} %"
          + (f" (run took {elapsed_s / 60:.1f} min)" if elapsed_s is not None else ""))
    for name, status in sorted(statuses.items()):
        if status != "killed":
            diff = subprocess.run(MUTMUT + ["show", name], cwd=REPO, capture_output=True, text=True).stdout
            changed = [line for line in diff.splitlines() if line[:1] in "+-" and line[:3] not in ("+++", "---")]
            print(f"\n{status}: {name}\n    " + "\n    ".join(changed))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only the score of the last run")
    parser.add_argument("--survivors", action="store_true", help="run again only what survived the last run "
                        "(after adding tests to files already in the selection)")
    parser.add_argument("--max-children", type=int, default=2, help="mutants tested in parallel (default 2)")
    args = parser.parse_args()
    if args.report:
        return report()
    start = time.monotonic()
    names = patterns()
    before = {}
    if args.survivors:
        names = [name for name, status in results().items() if in_scope(name) and status != "killed"]
        if not names:
            return report()
        before = _metas()
    subprocess.run(MUTMUT + ["run", "--max-children", str(args.max_children), *names], cwd=REPO, check=True)
    if before:
        keep_earlier_verdicts(before)
    return report(time.monotonic() - start)


if __name__ == "__main__":
    sys.exit(main())
