#!/usr/bin/env python3
"""Mutation testing of myod's safety-critical code with mutmut: do the tests notice a deliberate bug?

    .venv/bin/pip install -e '.[mutation]'
    .venv/bin/python tools/mutation.py            # run the scope below, print the score and survivors
    .venv/bin/python tools/mutation.py --report   # the score of the last run, without running
    .venv/bin/python tools/mutation.py --survivors   # after adding tests: the survivors again (mutmut also
                                                     # re-tests what the changed tests cover: nearly a whole
                                                     # run; verdicts it does not reach are kept)
    .venv/bin/python tools/mutation.py --resume      # an unfinished run (stopped, or code changed since):
                                                     # only the mutants with no verdict yet
    .venv/bin/python tools/mutation.py --sample 150  # a uniform random sample of the scope, each mutant
                                                     # judged by its own module's tests (OWN_TESTS): the
                                                     # score with its 95 % interval, in about an hour

mutmut (configured in pyproject.toml, ``[tool.mutmut]``) copies the code to ``mutants/``, makes one small
change at a time (a flipped comparison, a changed constant, a removed call) and runs the tests that
execute the changed function. A mutant no test fails on ("survived") is a bug CI would not catch.

The scope is the code a robot's safety depends on, function by function: the watchdog, the supervisor,
the loop's safety paths, the DEP update, live-parameter validation, jog, --find-kappa's ramp, the CAN driver's checks, the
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
    "myod.safety.watchdog": ["Watchdog.__init__", "Watchdog.last", "Watchdog.state", "Watchdog.restore",
                      "Watchdog.filter", "Watchdog._tension", "Watchdog._tell", "Watchdog._hold", "Watchdog._trips"],
    "myod.safety.supervisor": ["Supervisor.__init__", "Supervisor.controlling", "Supervisor.ramping_home", "Supervisor._enter",
                        "Supervisor.start", "Supervisor.trip", "Supervisor.fail", "Supervisor.shutdown",
                        "Supervisor.command"],
    "myod.control.loop": ["ControlLoop.submit", "ControlLoop.submit_params", "ControlLoop.submit_jog",
                  "ControlLoop.apply_params", "ControlLoop._carry_out", "ControlLoop._serve_requests",
                  "ControlLoop._jog", "ControlLoop._answer", "ControlLoop.step", "ControlLoop._control",
                  "ControlLoop._check_link", "ControlLoop._record", "ControlLoop.restore", "ControlLoop._target",
                  "ControlLoop.shutdown", "ControlLoop._check_frozen"],
    "myod.control.requests": ["RequestQueue.refuse_waiting"],
    "myod.control.kappa_ramp": ["KappaRamp.__init__", "KappaRamp.on_cycle", "KappaRamp._end_stair", "KappaRamp._abort"],
    "myod.control.snapshot": ["_Checker.number", "_Checker.vector", "_Checker.finite_tree", "check_snapshot",
                              "_check_controller", "_check_watchdog"],
    "myod.safety.trips": ["ramp_home", "LoopTrips.__init__", "LoopTrips.valid", "LoopTrips.invalid",
                          "LoopTrips.backend", "LoopTrips.cleared", "LoopTrips.overrun"],
    "myod.control.dep": ["_positive", "DEP.__init__", "DEP.kappa", "DEP.tau", "DEP.set_bias", "DEP.reset", "DEP.state",
                 "DEP.restore", "DEP._learn", "DEP._apply", "DEP.step", "DEP._model"],  # not normalised: display only
    "myod.control.params": ["validate"],
    "myod.control.jog": ["in_range", "jog_goal", "jog_request", "Jog.__init__", "Jog.__call__"],
    "drivers.can_backend": ["calibration_from_config", "CanBackend.faults", "CanBackend.estop", "CanBackend.read",
                            "CanBackend._await_samples", "CanBackend.write", "CanBackend._on_status",
                            "CanBackend._on_heartbeat", "CanBackend._on_ack", "CanBackend._on_fault"],
    "drivers.protocol": ["Protocol.decode"],
    "drivers.motorboard": ["check_motor_ids", "Mechanics.position_m", "Mechanics.spring_m",
                           "MotorBoardBackend.read", "MotorBoardBackend.write", "MotorBoardBackend.link_lost",
                           "MotorBoardBackend.faults", "MotorBoardBackend.estop", "MotorBoardBackend.clear_faults",
                           "MotorBoardBackend._send_duty", "MotorBoardBackend._rejected",
                           "MotorBoardBackend._drain_one", "MotorBoardBackend._note_foreign"],
    "drivers.motor_safety": ["MotorLatches.latch", "MotorLatches.rejected",
                             "MotorLatches.check_readings", "MotorLatches.check_drive", "MotorLatches.faults",
                             "MotorLatches.clear"],
    "drivers.transport": ["CanTransport.receive"],
    "drivers.guard": ["Guard.__init__", "Guard.poll", "Guard._read", "Guard.run"],
    "sim_backend.boards": ["BoardEmulator._host_seen", "BoardEmulator._on_estop", "BoardEmulator._on_setpoints",
                           "BoardEmulator._on_command", "BoardEmulator._latch", "BoardEmulator._targets",
                           "BoardEmulator.advance"],
}


# Each module's own tests: in a --sample run a mutant is judged by these only. The whole selection runs
# every lockstep test of the arm for a mutant in any function a cycle calls (3-5 minutes each, more than
# a day of CPU for the scope on two cores); a module's own tests decide it in seconds to about two
# minutes. A mutant they miss and a lockstep run elsewhere would catch counts as a survivor: the sampled
# score is a lower bound of the whole selection's.
OWN_TESTS: dict[str, list[str]] = {
    "myod.safety.watchdog": ["test_watchdog", "test_safety"],
    "myod.safety.supervisor": ["test_supervisor", "test_safety"],
    "myod.safety.trips": ["test_safety", "test_loop"],
    "myod.control.loop": ["test_loop", "test_safety", "test_requests"],
    "myod.control.requests": ["test_requests", "test_loop"],
    "myod.control.snapshot": ["test_snapshot"],
    "myod.control.dep": ["test_dep"],
    "myod.control.params": ["test_params", "test_config", "test_loop"],
    "myod.control.jog": ["test_requests"],
    "myod.control.kappa_ramp": ["test_kappa_ramp"],
    "drivers.can_backend": ["test_can"],
    "drivers.protocol": ["test_can", "test_codec"],
    "drivers.transport": ["test_can", "test_motorboard"],
    "drivers.motorboard": ["test_motorboard", "test_motor_faults"],
    "drivers.motor_safety": ["test_motor_faults", "test_motorboard"],
    "drivers.guard": ["test_guard"],
    "sim_backend.boards": ["test_can"],
}
SAMPLE_FILE = REPO / "mutants" / "myod-sample.json"  # the names of the last --sample run
WARM_UP = "myod.control.dep.x__positive__mutmut_1"


def patterns() -> list[str]:
    """mutmut's mutant names: ``module.x_function__mutmut_N`` and ``module.xǁClassǁmethod__mutmut_N``."""
    out = []
    for module, functions in SCOPE.items():
        for function in functions:
            cls, _, name = function.rpartition(".")
            out.append(f"{module}.xǁ{cls}ǁ{name}__mutmut_*" if cls else f"{module}.x_{name}__mutmut_*")
    return out


# Every survivor, explained: (function, a regex its mutated line matches, kind, why). EQUIVALENT: the same
# behaviour by construction, left out of the score. UNREACHABLE: a path no config of this arm or no host
# frame takes. TIMING: when or how often, on the wall clock (tests assert behaviour, not speed;
# tools/bench.py measures it). DIAGNOSTIC: what a report or counter shows, not what the robot does.
# GAP: behaviour no fast test holds yet (named, to be closed).
EQUIVALENT, UNREACHABLE, TIMING, DIAGNOSTIC, GAP = "equivalent", "unreachable", "timing", "diagnostic", "gap"
_DEFAULT_NODE = "node=None is encode's default: the same call"
_CONTINUOUS = "a continuous value (a time, a position, a tension) that never equals the bound exactly"
_FALSY = "None for False: only its truth is read"
_SIGN = "the direction is +1 or -1: dividing by it is multiplying by it"
_NO_DISPLACEMENT = "displacement mode: the host always sends position mode"
_NO_TENDONLESS = "a motor without a tendon (pretension < 0 holds its position): no config of this arm has one"
_BEYOND_DBC = "a board or slot number beyond the DBC's three boards of four slots: no host frame carries one"
_PPM = "1 ppm of a configured length or period (15 nm of pretension): below every sensor's resolution"
_SAME_BOARDS = "the host configures every board alike: board 1's period and mode are board 0's"
_DTYPE = "dtype=float dropped on data that is float already (myod's own snapshots: JSON numbers, lists of bools)"
_OUT = "an out= buffer dropped: numpy allocates a new array with the same values"
_REPORTED = "a figure of health() (reaction times, sample ages, saturation, counts of frames): reported, not acted on"
_HISTORY = "a history buffer one entry longer: only its newest entries are read"
_PLACEHOLDER = "xdot_0 is a placeholder no step reads (learning starts at t - theta >= 1)"
EXPLAINED: list[tuple[str, str, str, str]] = [
    # the watchdog, the supervisor, the loop, the snapshot checks
    ("_Checker.vector", r"len\(self\.problems\) > (19|21)|len\(self\.problems\) >= 20", DIAGNOSTIC,
     "how many problems a refusal lists before it cuts the rest short"),
    ("Watchdog.filter", r"clip\((setpoint|desired), -1\.0, 2\.0", EQUIVALENT,
     "the final clamp to [floor, 1] caps it anyway; only that clamp's own bound matters (killed)"),
    ("Supervisor.__init__", r"self\.stopping = None", EQUIVALENT, _FALSY),
    ("ControlLoop._control", r"valid = None", EQUIVALENT, _FALSY),
    ("ControlLoop._control", r"self\.source\(x, None\)", GAP,
     "no source in the fast selection reads the measurement (calibrate's sweeps do: test_calibrate, slow)"),
    ("ControlLoop.shutdown", r"lockstep=None|hold_ramp_s \+ 0\.2, on_cycle", TIMING,
     "the ramp home on the wall clock instead of in lockstep: the same commands, slower"),
    ("LoopTrips.overrun", r"now - 2\.0|>= now - 1\.0|> now - 1\.0", TIMING, "the overrun window's width, on the wall clock"),
    ("LoopTrips.__init__", r"_grace_until = 1$", TIMING,
     "a backend fault in the very first cycle (step 0) trips one cycle later"),
    ("LoopTrips.backend", r"steps > self\._grace_until", TIMING,
     "the grace after clear_fault one cycle longer"),
    ("Watchdog.restore", r"dtype=None|\[name\], \)|np\.array\(saved, \)", EQUIVALENT, _DTYPE),
    # the DEP controller
    ("DEP._apply", r"out=None|out=self\._buf\) .*|np\.square\(C, \)", EQUIVALENT, _OUT),
    ("DEP._learn", r"out=None|scaled, \)", EQUIVALENT, _OUT),
    ("DEP._model", r"_M_is_identity\) and False", EQUIVALENT, "M @ xdot with M the identity: the same numbers, slower"),
    ("DEP.restore", r"dtype=None|\], \)|\(v, \)", EQUIVALENT, _DTYPE),
    ("DEP.step", r"np\.tanh\(pre, (out=None)?\)", EQUIVALENT, _OUT),
    ("DEP.step", r"np\.array\(x, (dtype=None)?\)", EQUIVALENT, "the loop's measurements are float arrays already: still a copy"),
    ("DEP.__init__", r"soft_start: int = 1", EQUIVALENT, "soft start over 1 step: the gain at t = 0 is 1 either way"),
    ("DEP.__init__", r"_M_is_identity = (None|bool\(None\))|array_equal\(None|array_equal\(self\.M, None\)|"
     r"np\.eye\(self\.n_motors, None\)|np\.eye\(self\.n_sensors\)|np\.eye\(self\.n_motors, \)|"
     r"n_motors != self\.n_sensors", EQUIVALENT,
     "the identity shortcut for M off (or its test changed): M @ xdot with M the identity, the same numbers; "
     "every config of the arm has as many sensors as motors"),
    ("DEP.__init__", r"asarray\(bias, (None)?\)|np\.array\(bias, (dtype=None)?\)", EQUIVALENT,
     "the bias stays an int array if given as ints: added to the float pre-activation, the same numbers"),
    ("DEP.__init__", r"self\._buf = None", EQUIVALENT, "no scratch buffer: numpy allocates a new one, same values"),
    ("DEP.reset", r"half = 1|theta \+ 2|half \+ 2", EQUIVALENT, _HISTORY),
    ("DEP.restore", r"is None\) and False", EQUIVALENT, _PLACEHOLDER),
    ("DEP.step", r"zeros_like\(None\)", EQUIVALENT, _PLACEHOLDER),
    ("DEP.step", r"self\.t - half (> 0|>= 1)", EQUIVALENT, "Cd x: Cd is still 0 at t = half (it learns from t = half + theta + 1)"),
    # the CAN driver (myod's boards)
    ("CanBackend.estop", r'encode\("EStop", Engage', EQUIVALENT, _DEFAULT_NODE),
    ("CanBackend.read", r'encode\("Sync", Sequence', EQUIVALENT, _DEFAULT_NODE),
    ("CanBackend.write", r'encode\("Sync", Sequence', EQUIVALENT, _DEFAULT_NODE),
    ("CanBackend._await_samples", r".", TIMING,
     "the sample-driven wait's exit: in lockstep the emulated boards sample only in the physics step after "
     "the wait, so every wait runs to its bound whatever decides it (test_can counts 50 late of 50); what it "
     "decides shows in real time only (test_can_processes, slow)"),
    ("CanBackend.read", r"self\._cycle >= limit", DIAGNOSTIC, "stale cycles counted from one cycle earlier at start-up"),
    ("CanBackend.read", r"where < 1\.0 \+ margin|where > -1\.0", EQUIVALENT, _CONTINUOUS),
    ("CanBackend.write", r"1000\.0, 3\)", EQUIVALENT, "rounding finer than the DBC's 0.01 mm: the same frame"),
    ("CanBackend.write", r"checked=(None|True)|board, Mode=", EQUIVALENT,
     "the strict range check of set points already clamped into range: slower, the same frame"),
    ("CanBackend.faults", r"STATE_NAMES\.get\(link\.state(, None|, )?\)", DIAGNOSTIC,
     "the name of a board state the DBC's value table lacks: the trip happens either way"),
    ("CanBackend._on_ack", r"proto\.ARMED, 1$", DIAGNOSTIC,
     "an armed board's latch as the host keeps it: the next heartbeat overwrites it, nothing reports it while armed"),
    ("CanBackend._on_heartbeat", r'counters\["unknown_board"\]', UNREACHABLE,
     "a heartbeat of a board the config lacks: the arm's 11 muscles use all three boards the DBC defines"),
    ("CanBackend._on_heartbeat", r"proto\.BOOT\) and False", DIAGNOSTIC,
     "a rebooted board is reported as waiting for the operator either way"),
    ("CanBackend._on_status", r"_newest_status = None", DIAGNOSTIC, _REPORTED),
    ("CanBackend.write", r"time\.time\(\) \+ self\._newest_status|_newest_status = 1\.0", DIAGNOSTIC, _REPORTED),
    ("Protocol.decode", r"decode_choices=None", EQUIVALENT, _FALSY),
    ("Protocol.decode", r"message\.length and len\(msg\.data\)", EQUIVALENT,
     "a received frame's DLC is its data's length (python-can and SocketCAN build it so): either test says it"),
    ("Protocol.decode", r"value > low - tolerance|value < high \+ tolerance", EQUIVALENT,
     "a raw value exactly at a range end plus its tolerance (half a scale step): off the grid of raw values"),
    # the motor-board profile and its guard (the existing boards)
    ("Mechanics.position_m", r"/ self\.direction", EQUIVALENT, _SIGN),
    ("MotorBoardBackend.write", r"/ self\.mechanics\.direction", EQUIVALENT, _SIGN),
    ("MotorBoardBackend.write", r"spring <= self\._floor_m", EQUIVALENT, _CONTINUOUS),
    ("MotorBoardBackend.write", r"\+ o\.kd_duty_per_m_s \* velocity", UNREACHABLE,
     "velocity feedback: kd_duty_per_m_s is 0 in every shipped config (the back-EMF damps enough)"),
    ("MotorBoardBackend.read", r"where < 1\.0 \+ margin|where > -1\.0|where < high\)", EQUIVALENT, _CONTINUOUS),
    ("MotorBoardBackend.read", r"self\._cycle >= self\.stale_after_cycles", DIAGNOSTIC,
     "stale cycles counted from one cycle earlier at start-up"),
    ("MotorBoardBackend.write", r"_cycles_written (\+= 2|= 1$)|_saturated_cycles (=|-=|\+=) bool|"
     r"time\.time\(\) \+ self\._newest_status|_newest_status = 1\.0", DIAGNOSTIC, _REPORTED),
    ("MotorBoardBackend._send_duty", r"np\.clip\(duty, (None, DUTY_MAX|-DUTY_MAX, None)\)", EQUIVALENT,
     "write() has clipped every duty to +-duty_limit (at most DUTY_MAX), the other callers send 0: a second clip"),
    ("MotorBoardBackend._send_duty", r"_heartbeat_seq - 1\)", EQUIVALENT,
     "the heartbeat's sequence counting down: the guard wants it to change, either way"),
    ("MotorBoardBackend._send_duty", r'"MotorCommand", k, checked=True', EQUIVALENT,
     "the same bytes, checked against the DBC's ranges first (slower)"),
    ("MotorBoardBackend._drain_one", r'counters\["foreign_heartbeats"\] -= 1', DIAGNOSTIC,
     "the count of another daemon's heartbeats health() reports (the trip and its log line are held)"),
    ("CanTransport.receive", r"short_error\(None\)", DIAGNOSTIC, "the wording of a lost link's reason"),
    ("MotorBoardBackend._drain_one", r'counters\["foreign_commands"\]', DIAGNOSTIC,
     "the count of motor commands from another node (a second daemon): reported in health(), not acted on"),
    ("MotorBoardBackend.clear_faults", r"_estopped = None", EQUIVALENT, _FALSY),
    ("MotorBoardBackend.clear_faults", r"self\._cycle \+ seen\[0\] <= 1|seen\[0\] < 1|seen\[0\] <= 2", DIAGNOSTIC,
     "whether a sender still commanding at clear_fault is logged again: its next frame, the same cycle, "
     "makes it a fault again either way"),
    ("MotorBoardBackend._note_foreign", r"- cycle >= self\.FOREIGN_HOLD_CYCLES", TIMING,
     "another sender's fault held one cycle less (of 100)"),
    ("MotorLatches.clear", r"self\.latched\[:\] = None", EQUIVALENT, "None stored in a bool array is False"),
    ("MotorLatches.latch", r"latch_count = 1$", DIAGNOSTIC, "the count of latches health() reports"),
    ("MotorBoardBackend.faults", r"found = \[", DIAGNOSTIC,
     "bus-off and a stall at once: only the stall named (the trip happens either way)"),
    ("Guard.__init__", r'getattr\(options, "motor_board", \)', EQUIVALENT,
     "the can backend's options always have motor_board: no default needed"),
    ("Guard.__init__", r"_next_zero = 1\.0", EQUIVALENT, "the monotonic clock is far beyond 1 s"),
    ("Guard.__init__", r"isinstance\(transports, list\)\) or True", UNREACHABLE,
     "every caller (guard_for, the tests) gives a list of transports"),
    ("Guard.__init__", r"self\.zeroing = np\.zeros\(self\.n, (dtype=None)?\)", EQUIVALENT,
     "zeros as floats: only their truth is read, and the first poll replaces them"),
    ("Guard.__init__", r"_next_report = (None|1\.0)|_reported_episodes = (None|1)$", EQUIVALENT,
     "set by the first take-over's report before anything reads them"),
    ("Guard._read", r"^\+\s+break$", TIMING,
     "a frame it cannot decode ends this poll's reading; the frames behind it wait in the socket for the "
     "next poll, 1 ms later"),
    ("Guard._read", r">= self\.silence_s", EQUIVALENT, _CONTINUOUS),
    ("Guard.poll", r">= self\.silence_s|now > self\._next_zero", EQUIVALENT, _CONTINUOUS),
    ("Guard.poll", r"zeroing\.any\(\) or now >= self\._next_zero", EQUIVALENT,
     "no motor to stop: the loop over them sends nothing, only the next repeat's time moves"),
    ("Guard.poll", r"Unused=1\.0", EQUIVALENT, "the API's unused field: the boards ignore it"),
    ("Guard.run", r"poll_s: float = 1\.001", TIMING, "the guard's poll interval (tools/bench.py measures its reaction)"),
    # the emulated boards (myod's protocol)
    ("BoardEmulator._latch", r"Detail=1", DIAGNOSTIC, "a fault frame's Detail: the host logs Code and Muscle"),
    ("BoardEmulator._on_command", r"frame\.node > len|slot <= proto\.SLOTS_PER_BOARD", UNREACHABLE, _BEYOND_DBC),
    ("BoardEmulator._on_setpoints", r"frame\.node <= len|len\(self\.boards\)\) or True", UNREACHABLE, _BEYOND_DBC),
    ("BoardEmulator._on_command", r"value >= 0|value > 1", UNREACHABLE,
     "a TIMEOUT or STATUS_PERIOD of 0 or 1: the host sends host_timeout_ms >= 10 and a period of 0 or >= 1000 us"),
    ("BoardEmulator._on_command", r"/ 1000001\.0", EQUIVALENT, _PPM),
    ("BoardEmulator._on_command", r"not board\.latched or board\.state", EQUIVALENT,
     "a latched board is in HOLD, never READY or ARMED: the condition is the same"),
    ("BoardEmulator._on_command", r"configured\) (and False|or True)", UNREACHABLE,
     "CLEAR_FAULTS to a board not configured: the host configures a board before it clears it"),
    ("BoardEmulator._on_command", r"command != proto\.CMD_REBOOT|ok = (None|True)$|else 2", UNREACHABLE,
     "REBOOT and command numbers beyond the protocol: the host never sends them (and reads any result but 0 as refused)"),
    ("BoardEmulator._targets", r"break$", EQUIVALENT, "the empty slot is the last of its board in every config of the arm"),
    ("BoardEmulator._targets", r"following or board\.mode|board\.mode != proto\.MODE_DISPLACEMENT|target\[i\] = None|"
     r"path\[i\] \+ board\.setpoint_m", UNREACHABLE, _NO_DISPLACEMENT),
    ("BoardEmulator._targets", r"pretension >= 0 or|is not None or|pretension > 0|home_m\[i\] - board\.hold", UNREACHABLE,
     _NO_TENDONLESS),
    ("BoardEmulator.advance", r"self\.boards\[1\]", EQUIVALENT, _SAME_BOARDS),
    ("BoardEmulator.advance", r"_sample_due = None", EQUIVALENT, _FALSY),
    ("BoardEmulator.advance", r"_sample_due = True", EQUIVALENT,
     "sampling due again at once: in sample-driven mode a Sync arrives every cycle anyway"),
    ("BoardEmulator.advance", r"_next_status - period,|now - 0\.5 \* period|_next_status \+ 1e-9|"
     r"_next_status - 1\.000000001", EQUIVALENT,
     "the status schedule when the status period is the control period: a status every cycle either way"),
    ("BoardEmulator.advance", r"_next_heartbeat - 1\.000000001", TIMING, "the heartbeat a second early (1 Hz either way)"),
    ("BoardEmulator._on_command", r"self\.reboot\(None\)", UNREACHABLE,
     "REBOOT: the host never sends it"),
    ("BoardEmulator._on_setpoints", r"dropped_commands (=|\+=) (1|2)$", DIAGNOSTIC,
     "the count of set points a board dropped (it is not armed): reported by the Aux frame, not acted on"),
    ("BoardEmulator.advance", r">= board\.timeout_s|now > self\._next", EQUIVALENT, _CONTINUOUS),
]


NOT_TESTED = "not checked"  # mutmut's status of a mutant with no verdict


def function_of(name: str, compiled=re.compile(r"^(?P<module>[\w.]+?)\.(?:xǁ(?P<cls>\w+)ǁ|x_)(?P<fn>\w+?)"
                                                r"__mutmut_\d+$")) -> str | None:
    """The in-scope function ("Class.method" or "function") a mutant name belongs to, or None."""
    match = compiled.match(name)
    if match is None:
        return None
    function = f"{match['cls']}.{match['fn']}" if match["cls"] else match["fn"]
    return function if function in SCOPE.get(match["module"], []) else None


def in_scope(name: str) -> bool:
    return function_of(name) is not None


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


def explain(function: str, changed: list[str]) -> tuple[str, str, str, str] | None:
    """The EXPLAINED entry (function, pattern, kind, why) for a survivor, by its function and mutated line."""
    mutated = [line for line in changed if line.startswith("+")]
    for entry in EXPLAINED:
        if entry[0] == function and any(re.search(entry[1], line) for line in mutated):
            return entry
    return None


def own_tests_only() -> None:
    """Leave each mutated function only its module's own tests (OWN_TESTS) in mutmut's record of which
    tests cover it. mutmut keeps the tests' durations, so it does not collect them again."""
    path, whole_path = REPO / "mutants" / "mutmut-stats.json", REPO / "mutants" / "myod-stats-whole.json"
    stats = json.loads(path.read_text())
    # mutmut's own record is kept apart, so that each pruning starts from it (with what mutmut learnt
    # since about new tests), not from the last pruning; tests that are gone are dropped.
    whole = json.loads(whole_path.read_text()) if whole_path.exists() else {}
    existing = set(stats["duration_by_test"])
    for function, tests in stats["tests_by_mangled_function_name"].items():
        whole[function] = sorted((set(whole.get(function, [])) | set(tests)) & existing)
    whole_path.write_text(json.dumps(whole))
    covering = stats["tests_by_mangled_function_name"] = {f: list(tests) for f, tests in whole.items()}
    for function, tests in covering.items():
        own = OWN_TESTS.get(function.partition(".x")[0])
        if own is not None:
            covering[function] = [t for t in tests if Path(t.partition("::")[0]).stem in own]
    path.write_text(json.dumps(stats))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % (Wilson score) interval of a proportion k/n: sound near 100 %, where the normal one is not."""
    if n == 0:
        return 0.0, 1.0
    p, spread = k / n, z * z / n
    centre = (p + spread / 2) / (1 + spread)
    half = z * ((p * (1 - p) + spread / 4) / n) ** 0.5 / (1 + spread)
    return centre - half, centre + half


def sample(n: int, seed: int, max_children: int) -> list[str]:
    """A fresh run of ``n`` mutants drawn uniformly from the scope (after mutmut generated them all and
    learnt which tests cover what), each judged by its own module's tests."""
    import random
    import shutil

    shutil.rmtree(REPO / "mutants", ignore_errors=True)  # a clean record: no verdict of another run
    _link_configs()
    # Generates every mutant and collects the tests' coverage (mutmut wants a mutant to test: one of a
    # function its own tests decide in a second).
    subprocess.run(MUTMUT + ["run", "--max-children", str(max_children), WARM_UP], cwd=REPO, check=True)
    names = sorted(name for name in results() if in_scope(name))
    chosen = sorted(random.Random(seed).sample(names, min(n, len(names))))
    SAMPLE_FILE.write_text(json.dumps({"seed": seed, "of": len(names), "names": chosen}))
    own_tests_only()
    subprocess.run(MUTMUT + ["run", "--max-children", str(max_children), *chosen], cwd=REPO, check=True)
    return chosen


def _link_configs() -> None:
    link = REPO / "mutants" / "myod" / "configs"  # mutmut copies files, not the package's link to configs/
    if not link.is_symlink():
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(Path("..") / "configs")


def report(elapsed_s: float | None = None, sampled: list[str] | None = None) -> int:
    statuses = {name: status for name, status in results().items() if in_scope(name)}
    if sampled is not None:
        statuses = {name: statuses.get(name, NOT_TESTED) for name in sampled}
    counts = Counter(statuses.values())
    total = len(statuses)
    if not total:
        print("no mutants in scope: run without --report first", file=sys.stderr)
        return 2
    untested = counts.pop(NOT_TESTED, 0)
    statuses = {name: status for name, status in statuses.items() if status != NOT_TESTED}
    total = len(statuses)
    lines, kinds, used = [], Counter(), set()
    for name, status in sorted(statuses.items()):
        if status == "killed":
            continue
        diff = subprocess.run(MUTMUT + ["show", name], cwd=REPO, capture_output=True, text=True).stdout
        changed = [line for line in diff.splitlines() if line[:1] in "+-" and line[:3] not in ("+++", "---")]
        entry = explain(function_of(name), changed) if status == "survived" else None
        if entry is not None:
            used.add(entry)
        kind, why = entry[2:] if entry else (("caught", "the tests hang: CI fails") if status == "timeout"
                                             else ("UNEXPLAINED", ""))
        kinds[kind] += 1
        lines.append(f"\n{status}: {name}  [{kind}] {why}\n    " + "\n    ".join(changed))
    killed, caught, equivalent = counts["killed"], counts["killed"] + counts["timeout"], kinds[EQUIVALENT]
    print("\n".join(lines))
    print(f"\nmutants in scope: {total}; " + ", ".join(f"{status} {n}" for status, n in counts.most_common()))
    print("survivors by reason: " + ", ".join(f"{kind} {n}" for kind, n in kinds.most_common()))
    print(f"killed: {killed}/{total} = {100.0 * killed / total:.1f} %; caught (killed or hung): "
          f"{100.0 * caught / total:.1f} %"
          + (f" (run took {elapsed_s / 60:.1f} min)" if elapsed_s is not None else ""))
    print(f"score, equivalent mutants left out: {caught}/{total - equivalent} = "
          f"{100.0 * caught / (total - equivalent):.1f} %")
    if sampled is not None:
        low, high = wilson(caught, total - equivalent)
        print(f"SAMPLE of the scope (each mutant judged by its own module's tests): the scope's score, "
              f"equivalent ones left out, is {100 * low:.1f}-{100 * high:.1f} % (95 % interval)")
    if untested:
        print(f"UNFINISHED: {untested} mutants in scope have no verdict yet (the run was stopped, or their code "
              "changed since): the figures above are of the tested ones only; run --resume")
        return 1
    for fn, pattern, _, _ in (entry for entry in EXPLAINED if entry not in used and sampled is None):
        print(f"note: no survivor of {fn} matches {pattern!r} any more (killed, or the code changed)")
    return 1 if kinds["UNEXPLAINED"] else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only the score of the last run")
    parser.add_argument("--survivors", action="store_true", help="run again only what survived the last run "
                        "(after adding tests to files already in the selection)")
    parser.add_argument("--resume", action="store_true", help="test only the mutants in scope with no verdict "
                        "yet (a run that was stopped; functions changed since the last run)")
    parser.add_argument("--sample", type=int, metavar="N", help="a fresh run of N mutants drawn at random from "
                        "the scope, each judged by its own module's tests (OWN_TESTS); --report then reports it")
    parser.add_argument("--seed", type=int, default=2026, help="the sample's seed (default 2026)")
    parser.add_argument("--max-children", type=int, default=2, help="mutants tested in parallel (default 2)")
    args = parser.parse_args()
    sampled = json.loads(SAMPLE_FILE.read_text())["names"] if SAMPLE_FILE.exists() else None
    if args.report:
        return report(sampled=sampled)
    start = time.monotonic()
    if args.sample:
        chosen = sample(args.sample, args.seed, args.max_children)
        return report(time.monotonic() - start, sampled=chosen)
    if not (args.survivors or args.resume):
        SAMPLE_FILE.unlink(missing_ok=True)  # the whole scope from here on
        sampled = None
    names = patterns()
    before = {}
    if args.survivors or args.resume:
        wanted = {NOT_TESTED} if args.resume else None
        names = [name for name, status in results().items()
                 if in_scope(name) and (status in wanted if wanted else status != "killed")
                 and (sampled is None or name in sampled)]
        if sampled is not None:
            own_tests_only()
        if not names:
            return report(sampled=sampled)
        before = _metas()
    _link_configs()
    subprocess.run(MUTMUT + ["run", "--max-children", str(args.max_children), *names], cwd=REPO, check=True)
    if before:
        keep_earlier_verdicts(before)
    return report(time.monotonic() - start, sampled=sampled)


if __name__ == "__main__":
    sys.exit(main())
