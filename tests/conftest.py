"""Shared fixtures: configs built from the shipped default, so tests exercise what users run."""

from __future__ import annotations

import codecs
import copy
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from myod.config import DEFAULT_CONFIG, Config, parse_config, set_dotted
from tiers import (  # noqa: F401 (the tiers' hooks)
    _kept_in_its_tier, note_timing_trip, pytest_collection_modifyitems, pytest_configure, pytest_terminal_summary)

REPO = Path(__file__).resolve().parent.parent
MYOD = [sys.executable, "-m", "myod.cli"]


@pytest.fixture
def default_data() -> dict:
    """The default config file as plain data, to modify per test."""
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


@pytest.fixture
def direct_data(default_data) -> dict:
    """The default config on the in-process ``sim`` backend (no CAN in between): the fast lockstep."""
    default_data["backend"]["name"] = "sim"
    return default_data


def make_config(data: dict, **changes) -> Config:
    """parse_config on a deep copy of ``data`` with dotted-key changes, e.g. ``**{"dep.kappa": 0.1}``."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        set_dotted(data, dotted, value)
    return parse_config(data)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout_s: float = 30.0) -> bool:
    """Wait until something accepts connections on 127.0.0.1:port."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def summary_of(stdout: str) -> dict[str, str]:
    """The key/value lines after "summary:" in myod's output."""
    lines = stdout.split("summary:", 1)[1].strip().splitlines()
    return dict(line.split(None, 1) for line in lines)


# What a busy machine may rightly make a real-time daemon do (tests/tiers.py counts the tests that saw it).
TIMING_TRIPS = ("loop overruns within 1 s", "the loop was frozen for")


# With the boards in another process (``myod sim`` over TCP) that falls behind real time, its arm in slow
# motion and its frames late, a motor board's host-side latches rightly stop what they see too: a current
# at the emulated driver's limit (duty saturated on late samples), a motor that went silent.
SLOW_MOTION_TRIPS = ("(over-current)", "sends no status", "moves against its duty")  # ... or late frames
# show a motor still running the other way after its duty reversed


def third_party_warnings(stderr: str) -> list[str]:
    """Log lines at WARNING or above from a logger that is not myod's own (python-can, zenoh, PyOpenGL ...)."""
    own = ("myod", "drivers", "sim_backend")
    return [line for line in stderr.splitlines()
            if re.search(r" (WARNING|ERROR|CRITICAL) ", line) and not re.search(rf" (WARNING|ERROR|CRITICAL) "
                                                                                 rf"({'|'.join(own)})[.:]", line)]


def tripped_by_load(text: str, *, boards_in_another_process: bool = False) -> bool:
    """Whether ``text`` (a state, a summary, a log) names a timing trip: the real-time loop could not keep
    its rate, and held the arm, as it must. A real-time test accepts that instead of the behaviour it
    checks, and checks that the trip was this one; the end of the run reports how many did."""
    trips = TIMING_TRIPS + (SLOW_MOTION_TRIPS if boards_in_another_process else ())
    tripped = any(trip in text for trip in trips)
    if tripped:
        note_timing_trip(text)
    return tripped


def deep_merge(base: dict, extra: dict) -> dict:
    """``extra`` merged into ``base`` (nested mappings key by key); returns base."""
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            deep_merge(base[key], value)
        else:
            base[key] = value
    return base


def not_about_timing(data: dict) -> dict:
    """``data`` (a config) with the timing trips as lenient as the config allows, for real-time tests about
    something else (Zenoh, a link, the TUI, the wiring) on a busy machine: the loop may be late every
    cycle for a whole second or freeze for 2 s; over CAN, a board (another process, starved too) may be
    silent for a quarter of a second, and the sensors invalid for half of one, and myod's boards wait 1 s
    for the host. The trips themselves are tested in test_loop, test_safety, test_motor_faults, test_can."""
    rate = int(data.get("rate_hz", 100))
    data.setdefault("safety", {}).update(overruns_fault=rate, freeze_fault_s=2.0, invalid_cycles_fault=rate // 2)
    backend = data.get("backend", {})
    if backend.get("name") == "can":
        options = backend.setdefault("options", {})
        options["stale_after_cycles"] = max(options.get("stale_after_cycles", 3), rate // 4)
        if options.get("profile", "myod") == "myod":
            options["host_timeout_ms"] = 1000
    return data


def start_daemon(tmp_path, port: int, changes: dict | None = None, args: tuple = (), config: str = "sim.yaml",
                 **zenoh_options) -> subprocess.Popen:
    """``myod run`` as a process of its own on the shipped config, Zenoh on 127.0.0.1:port, its timing
    trips lenient (``not_about_timing``; ``changes`` may set them)."""
    data = not_about_timing(yaml.safe_load((REPO / "configs" / config).read_text()))
    data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{port}"], **zenoh_options}
    deep_merge(data, changes or {})
    path = tmp_path / f"daemon-{port}.yaml"
    path.write_text(yaml.safe_dump(data))
    return subprocess.Popen(MYOD + ["run", "--config", str(path), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> tuple[str, str]:
    proc.terminate()
    try:
        return proc.communicate(timeout=30)
    finally:
        proc.kill()


def plain_session(port: int):
    """A plain zenoh-python client session (no myod code) connected to 127.0.0.1:port."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(config)


class Output:
    """A process's output stream read as it comes, by a thread (prompts end without a newline): what a
    test waits on instead of sleeping for as long as an idle machine needs."""

    def __init__(self, proc: subprocess.Popen, stream) -> None:  # noqa: ANN001 - a pipe of proc
        self.proc, self.text, self._fd = proc, "", stream.fileno()
        self._decoder = codecs.getincrementaldecoder("utf-8")()  # a character may be split between reads
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while chunk := os.read(self._fd, 4096):
            self.text += self._decoder.decode(chunk)

    def wait_for(self, text: str, timeout: float) -> bool:
        """Whether ``text`` appeared within ``timeout`` s (False at once if the process ended without it)."""
        deadline = time.monotonic() + timeout
        while text not in self.text and time.monotonic() < deadline and self.proc.poll() is None:
            time.sleep(0.05)
        time.sleep(0.1)  # what the process wrote just before it ended
        return text in self.text

    def finish(self, timeout: float) -> str:
        self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return self.text


class VirtualClock:
    """A real-time loop's clock for tests of its timing rules (overruns, a frozen loop) that must not
    depend on the machine: time passes only while the loop sleeps, or when the test says a cycle took
    long (``clock.now += 0.03`` in ``on_cycle``). ``ControlLoop(..., clock=c, sleep=c.sleep)``."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self.now = start_s
        self.sleeps = 0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)
        self.sleeps += 1


def wait_for(predicate, timeout=20.0, step=0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return False


def get(session, key, payload=None, timeout=3.0):
    """One query, one reply: (True, body) or (False, error body)."""
    replies = list(session.get(key, payload=payload, timeout=timeout))
    assert len(replies) == 1, f"{len(replies)} replies to {key}"
    reply = replies[0]
    return (True, json.loads(reply.ok.payload.to_string())) if reply.ok else \
        (False, json.loads(reply.err.payload.to_string()))


def wait_alive(session, robot: str = "arm", timeout: float = 30.0) -> bool:
    return wait_for(lambda: any(r.ok for r in session.liveliness().get(f"myod/{robot}/alive", timeout=0.5)),
                    timeout=timeout)


# Scenarios whose ground truth reads beyond MuJoCo's state and changes during the run (a string shortened,
# a hand that grabs and lets go): what a copy or a replica of the arm must carry across.
CHANGING_SCENARIOS = {
    "pendulum": "extends: pendulum\nschedule: [{action: string_length, at: 1.0, length_m: 0.2, ramp_s: 1.0}]\n",
    "handshake": "extends: handshake\nschedule: [{action: grab, at: 1.0}, {action: release, at: 2.3}]\n",
}


def with_changing_scenario(tmp_path, config, scenario: str | None):
    """``config`` with CHANGING_SCENARIOS[scenario] (None: as it is)."""
    from sim_backend.scenarios import apply_scenario

    if scenario is None:
        return config
    own = tmp_path / f"{scenario}.yaml"
    own.write_text("description: x\n" + CHANGING_SCENARIOS[scenario])
    return apply_scenario(config, str(own))


def recorded_lockstep(tmp_path, config, name: str, *, threaded: bool, in_process: bool = False) -> list:
    """A seeded lockstep run of 3 s with a parameter change between cycles, recorded by the daemon's own
    ``LoopRecorder`` or (``in_process``) the recording's process, fed from the loop's thread or
    (``threaded``) the telemetry thread: (topic, time, message) in file order, the wall-clock stamp left out."""
    from myod.backend import SIM_EPOCH_S
    from myod.control.loop import ControlLoop
    from myod.interfaces.messages import MessageBuilder
    from myod.interfaces.record import LoopRecorder, read_messages
    from myod.interfaces.record_process import RecordingProcess
    from myod.interfaces.telemetry import Telemetry
    from myod.registry import create_backend

    loop = ControlLoop(config, create_backend(config))
    builder = MessageBuilder(loop)
    path = tmp_path / name
    recorder = (RecordingProcess(str(path), config, loop, builder, loop.backend.replica(), SIM_EPOCH_S)
                if in_process else LoopRecorder(path, config, loop, builder, SIM_EPOCH_S))
    telemetry = Telemetry(loop, builder, capacity_s=100.0) if threaded else None  # room for the run: none dropped
    if telemetry is not None:
        telemetry.add(recorder)
    loop.add_observer(telemetry or recorder)
    loop.run(duration_s=3.0, lockstep=True)
    loop.apply_params({"kappa": 0.5})  # an event between cycles
    loop.run(duration_s=0.5, lockstep=True)
    loop.stop_observers()
    loop.backend.close()
    assert telemetry is None or telemetry.dropped == loop.stats.telemetry_dropped == 0
    out = []
    for topic, t, message in read_messages(path):
        message.pop("stamp", None)  # the wall clock
        out.append((topic, t, message))
    return out
