"""``myod guard``'s rules, each on its own, in this process on python-can virtual buses and a fake clock
(no timing, no load dependence): it knows the daemon by its heartbeat, not by any command frame; it
tracks each motor's commands; it watches every bus. Against real processes and kill -9:
tests/test_motorboard.py."""

from __future__ import annotations

import logging
import time

import can
import pytest
import yaml

from conftest import REPO
from drivers.guard import Guard
from drivers.motorboard import MotorBoardOptions, profile_protocol
from drivers.transport import CanTransport
from myod.config import load_config, parse_config

TCP = REPO / "configs" / "motorboard-tcp.yaml"
N = 11


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Bench:
    """A guard on ``n_buses`` virtual buses; per bus a stand-in daemon and a stand-in board."""

    def __init__(self, config, bus_of=None, n_buses: int = 1) -> None:
        self.config = config
        self.protocol = profile_protocol(config, config.backend_options().motor_board or MotorBoardOptions())
        self.clock = Clock()
        channels = [f"guard-{time.monotonic_ns()}-{i}" for i in range(n_buses)]
        self.daemon = [can.Bus(interface="virtual", channel=c) for c in channels]
        self.board = [can.Bus(interface="virtual", channel=c) for c in channels]
        self.guard = Guard(config, [CanTransport(can.Bus(interface="virtual", channel=c), channel_name=f"can{i}")
                                    for i, c in enumerate(channels)], bus_of=bus_of, clock=self.clock)
        self.bus_of = bus_of or [0] * N
        self.sequence = 0

    def cycle(self, *, beat=(True,), commands=range(N), advance_seq: bool = True, dt: float = 0.01) -> None:
        """One 10 ms daemon cycle: the heartbeat on the buses where ``beat`` says so, and commands."""
        self.sequence += advance_seq
        for i, bus in enumerate(self.daemon):
            if beat[i % len(beat)]:
                bus.send(self.protocol.encode("HostHeartbeat", None, Sequence=self.sequence, Session=7))
        for k in commands:
            self.daemon[self.bus_of[k]].send(self.protocol.encode("MotorCommand", k, DutyCycle=0.25, Unused=0.0))
        self.clock.now += dt
        self.guard.poll()

    def zeros(self, bus: int = 0) -> set[int]:
        """The motors the guard sent duty 0 to on ``bus`` since the last call."""
        return set(self.zero_frames(bus))

    def zero_frames(self, bus: int = 0) -> list[int]:
        """The motor of each duty-0 frame the guard sent on ``bus`` since the last call, in order."""
        found = []
        while (msg := self.board[bus].recv(timeout=0)) is not None:
            frame = self.protocol.decode(msg)
            if frame.kind == "MotorCommand" and frame.signals["DutyCycle"] != 0.25:
                assert frame.signals["DutyCycle"] == 0.0
                found.append(frame.node)
        return found

    def close(self) -> None:
        for bus in self.daemon + self.board:
            bus.shutdown()
        self.guard.close()


@pytest.fixture
def bench():
    b = Bench(load_config(TCP))
    yield b
    b.close()


def test_nothing_while_the_daemon_beats_and_commands_then_every_motor_once_it_stops(bench):
    for _ in range(30):
        bench.cycle()
    assert bench.zeros() == set() and bench.guard.episodes == 0
    for _ in range(10):  # 100 ms of silence
        bench.cycle(beat=(False,), commands=())
    assert bench.zeros() == set(range(N)) and bench.guard.episodes == 1
    sent = bench.guard.zero_frames
    for _ in range(10):
        bench.cycle(beat=(False,), commands=())
    assert bench.guard.zero_frames - sent == 10 * N  # again every repeat_s, not once
    for _ in range(3):
        bench.cycle()
    bench.zeros()
    for _ in range(10):
        bench.cycle()
    assert bench.zeros() == set() and not bench.guard.stopping_motors


def test_another_senders_commands_are_not_taken_for_the_daemon(bench, caplog):
    """The daemon killed while another host (or myod jog, or a second guard) commands the motors: its
    commands prove nothing, every motor is stopped, and the other sender is reported."""
    for _ in range(30):
        bench.cycle()
    with caplog.at_level(logging.WARNING, logger="drivers.guard"):
        for _ in range(20):
            bench.cycle(beat=(False,), commands=[3])  # someone else commands motor 3 every cycle
    assert bench.zeros() == set(range(N))
    assert bench.guard.buses[0].foreign >= 10
    assert any("another sender, not taken for the daemon" in r.getMessage() for r in caplog.records)


def test_a_heartbeat_whose_sequence_stands_still_is_no_life_sign(bench):
    for _ in range(30):
        bench.cycle()
    for _ in range(10):  # a stuck adapter replaying one frame
        bench.cycle(advance_seq=False)
    assert bench.zeros() == set(range(N))


def test_a_motor_whose_own_commands_stop_is_stopped_alone(bench):
    for _ in range(30):
        bench.cycle()
    for _ in range(10):
        bench.cycle(commands=[k for k in range(N) if k != 5])
    assert bench.zeros() == {5}


def test_every_bus_is_watched_and_stopped_on_its_own():
    data = yaml.safe_load(TCP.read_text())
    data["backend"]["options"]["extra_buses"] = [{"channel": "can1", "muscles": ["biceps", "triceps", "biarticular"]}]
    config = parse_config(data)
    bus_of = [1 if name in ("biceps", "triceps", "biarticular") else 0 for name in config.muscle_names]
    bench = Bench(config, bus_of=bus_of, n_buses=2)
    try:
        for _ in range(30):
            bench.cycle()
        bench.zeros(0), bench.zeros(1)  # the guard's start, before the first heartbeat
        for _ in range(10):
            bench.cycle()
        assert bench.zeros(0) == set() and bench.zeros(1) == set()  # both buses beat: nothing
        for _ in range(10):  # the daemon's second bus went quiet (its adapter, or the daemon on it)
            bench.cycle(beat=(True, False), commands=[k for k in range(N) if bus_of[k] == 0])
        assert bench.zeros(0) == set() and bench.zeros(1) == {8, 9, 10}
    finally:
        bench.close()


def test_bring_up_takes_one_line_then_a_count(bench, caplog):
    """A daemon starting and stopping many times (bring-up, restarts): the first take-over in full,
    then no line per episode."""
    with caplog.at_level(logging.INFO, logger="drivers.guard"):
        for _ in range(20):
            for _ in range(10):
                bench.cycle(beat=(False,), commands=())
            for _ in range(10):
                bench.cycle()
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert bench.guard.episodes == 20 and len(warnings) == 1, [r.getMessage() for r in warnings]
    bench.clock.now += 61
    for _ in range(10):
        bench.cycle(beat=(False,), commands=())
    assert "took over 20 more time(s) (21 in all)" in caplog.records[-1].getMessage()


def test_a_guard_started_before_any_daemon_stops_every_motor_at_its_first_poll(bench):
    """Bring-up: the guard runs, no daemon yet. Its first poll, 100 ms on, already sends duty 0 to every
    motor, and its count of frames is the frames on the bus."""
    bench.clock.now += 0.1
    bench.guard.poll()
    assert bench.zero_frames() == list(range(N)) and bench.guard.zero_frames == N and bench.guard.episodes == 1


def test_duty_0_goes_out_every_repeat_s_however_often_the_guard_polls(bench):
    """The guard polls every millisecond; it repeats duty 0 every repeat_s (10 ms), not at every poll."""
    bench.clock.now += 0.1
    for _ in range(100):  # 100 ms of polls, 1 ms apart
        bench.guard.poll()
        bench.clock.now += 0.001
    assert len(bench.zero_frames()) == 10 * N


def test_a_second_daemon_session_and_another_sender_are_each_reported_once_then_counted(bench, caplog):
    with caplog.at_level(logging.INFO, logger="drivers.guard"):
        for _ in range(30):
            bench.cycle()
        sessions = [r for r in caplog.records if "another session" in r.getMessage()]
        assert sessions == []  # one daemon, one session: nothing to say
        bench.daemon[0].send(bench.protocol.encode("HostHeartbeat", None, Sequence=1, Session=8))  # a restart
        for _ in range(10):
            bench.cycle()
        sessions = [r for r in caplog.records if "another session" in r.getMessage()]
        assert len(sessions) == 1  # said once, not at every heartbeat
        for _ in range(200):  # the daemon gone, another sender commanding every motor: 2200 commands
            bench.cycle(beat=(False,))
    counts = [r.getMessage().rpartition("(")[2] for r in caplog.records if "another sender" in r.getMessage()]
    assert counts == ["1 so far)", "1000 so far)", "2000 so far)"], counts
    back = [i for i, r in enumerate(caplog.records) if "heartbeat is back" in r.getMessage()]
    assert back == []  # it never came back


def test_the_daemon_coming_back_is_said_once_after_the_take_over(bench, caplog):
    with caplog.at_level(logging.INFO, logger="drivers.guard"):
        for _ in range(10):
            bench.cycle()
        for _ in range(10):
            bench.cycle(beat=(False,), commands=())
        for _ in range(10):
            bench.cycle()
    messages = [r.getMessage() for r in caplog.records]
    took_over = next(i for i, m in enumerate(messages) if "sending duty 0" in m)
    back = [i for i, m in enumerate(messages) if "heartbeat is back" in m]
    assert len(back) == 1 and back[0] > took_over, messages


def test_run_polls_until_told_to_stop_or_a_bus_is_lost(bench):
    polls = []
    bench.clock.now += 0.1
    bench.guard.run(should_stop=lambda: len(polls) >= 5, tick=lambda: polls.append(bench.clock.now))
    assert len(polls) == 5 and len(bench.zero_frames()) == N
    bench.guard.buses[0].transport.lost = "receive: the adapter is gone"
    bench.guard.run(should_stop=lambda: False, tick=lambda: polls.append(bench.clock.now))
    assert len(polls) == 5  # a lost bus ends the run at once (exit 3: systemd restarts the guard)


def test_the_guard_uses_the_configs_own_ids_and_heartbeat():
    """A robot whose boards are set to other IDs (and a heartbeat ID of its own): the guard watches and
    stops those, not the profile's defaults."""
    data = yaml.safe_load(TCP.read_text())
    board = data["backend"]["options"].setdefault("motor_board", {})
    board.update(command_base=0x210, status_base=0x240, heartbeat_id=0x6F0)
    b = Bench(parse_config(data, "guard-ids"))
    try:
        for _ in range(5):
            b.cycle()
        assert b.zeros() == set() and b.guard.episodes == 0  # its heartbeat, on its own ID, is a life sign
        for _ in range(10):
            b.cycle(beat=(False,), commands=())
        ids = set()
        while (msg := b.board[0].recv(timeout=0)) is not None:
            ids.add(msg.arbitration_id)
        assert ids == {0x210 + k for k in range(N)}
    finally:
        b.close()
