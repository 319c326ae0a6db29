"""``myod scan``'s measurements of what the boards send (the motor boards' API does not say how often
they report): frames per second, DLCs and interval spread per ID from the bus's timestamps, and each
bus's load against the budget, checked against traffic whose answer is known by construction."""

from __future__ import annotations

import json
import time

import can
import pytest
import yaml

from conftest import REPO
from drivers.motorboard import MotorBoardOptions, profile_protocol
from drivers.protocol import frame_bits
from drivers.motorboard import BUS_LOAD_BUDGET as LOAD_BUDGET
from drivers.scan import scan
from drivers.transport import CanTransport
from myod.config import parse_config

N = 11


def motor_board_config(extra_buses: list[list[str]] | None = None):
    data = yaml.safe_load((REPO / "configs" / "motorboard-robot.yaml").read_text())
    data["backend"]["options"].update(interface="virtual", channel="can0")
    if extra_buses:
        data["backend"]["options"]["extra_buses"] = [{"channel": f"can{i + 1}", "muscles": names}
                                                     for i, names in enumerate(extra_buses)]
    return parse_config(data, "scan-test")


class Boards:
    """Motor boards' frames with the timestamps a bus would give them, queued for scan before it listens."""

    def __init__(self, config, n_buses: int = 1) -> None:
        self.protocol = profile_protocol(config, config.backend_options().motor_board)
        self.channels = [f"scan-{time.monotonic_ns()}-{i}" for i in range(n_buses)]
        self.listeners = [CanTransport(can.Bus(interface="virtual", channel=c), channel_name=f"can{i}")
                          for i, c in enumerate(self.channels)]
        self.senders = [can.Bus(interface="virtual", channel=c, preserve_timestamps=True) for c in self.channels]

    def report(self, motors, period_s: float, seconds: float, *, bus_of=None, jitter_s: float = 0.0,
               dlc: int = 8, t0: float = 1000.0, springs: dict[int, int] | None = None) -> None:
        """Status and aux frames of ``motors`` every ``period_s`` (+- ``jitter_s`` on every other one); each
        spring at 500 ticks unless ``springs`` says otherwise."""
        for i in range(round(seconds / period_s)):
            t = t0 + i * period_s + (jitter_s if i % 2 else 0.0)
            for k in motors:
                spring = (springs or {}).get(k, 500)
                for kind, signals in (("MotorStatus", {"Omega": 0.0, "Position": 100 * k}),
                                      ("MotorAux", {"Current": 10, "Spring": spring, "Unused1": 0, "Unused2": 0})):
                    msg = self.protocol.encode(kind, k, **signals)
                    msg.timestamp = t
                    if dlc != 8:
                        msg.data, msg.dlc = bytes(msg.data)[:dlc], dlc
                    self.senders[(bus_of or {}).get(k, 0)].send(msg)

    def host_commands(self, motors, period_s: float, seconds: float, t0: float = 1000.0) -> None:
        """A daemon's duty frames seen meanwhile: a host's, not the boards' load."""
        for i in range(round(seconds / period_s)):
            for k in motors:
                msg = self.protocol.encode("MotorCommand", k, DutyCycle=0.0, Unused=0.0)
                msg.timestamp = t0 + i * period_s
                self.senders[0].send(msg)

    def close(self) -> None:
        for bus in self.senders:
            bus.shutdown()


@pytest.fixture
def boards():
    made = []

    def make(config, n_buses: int = 1) -> Boards:
        made.append(Boards(config, n_buses))
        return made[-1]

    yield make
    for b in made:
        b.close()


def test_boards_reporting_at_1_khz_are_measured_and_one_bus_of_11_is_refused(boards):
    config = motor_board_config()
    bench = boards(config)
    bench.report(range(N), 0.001, 0.2)
    report = scan(config, 1.2, bench.listeners)
    data = report.as_dict()
    board_ids = [row for row in data["ids"] if not row["host"]]
    assert len(board_ids) == 2 * N
    for row in board_ids:
        assert row["frames"] == 200 and row["frames_per_s"] == pytest.approx(1000.0, rel=1e-3)
        assert row["dlc"] == [8] and row["interval_ms"]["p50"] == pytest.approx(1.0, abs=1e-6)
    # The known answer: 22 IDs x 1000 frames/s x 135 bits (8 bytes, worst-case stuffing) from the boards;
    # the daemon's 11 duty frames per 10 ms cycle and its heartbeat every 20 ms.
    bus = data["buses"][0]
    assert bus["boards_load"] == pytest.approx(2 * N * 1000 * frame_bits(8) / 1e6, rel=1e-3)
    assert bus["daemon_load"] == pytest.approx((N * 100 + 50) * frame_bits(8) / 1e6, rel=1e-3)
    assert bus["load"] == pytest.approx(3.125, abs=0.002) and bus["over_budget"]
    assert report.over_budget == ["can0"]
    text = "\n".join(report.lines())
    assert "OVER the 50 % budget" in text and "extra_buses" in text
    biceps = next(line for line in text.splitlines() if line.strip().startswith("biceps"))
    assert "MotorStatus and MotorAux 1000/s DLC 8, every 1.0 ms" in biceps
    json.dumps(data)  # the JSON form is JSON


def test_at_100_hz_a_split_fits_the_budget_and_the_spread_of_intervals_shows(boards):
    shoulder = ["shoulder_front", "shoulder_front_lat", "shoulder_lat", "shoulder_back_lat", "shoulder_back"]
    config = motor_board_config([shoulder])
    bench = boards(config, n_buses=2)
    on_second = {config.muscle_names.index(name): 1 for name in shoulder}
    bench.report(range(N), 0.010, 1.0, bus_of=on_second, jitter_s=0.002)
    report = scan(config, 1.2, bench.listeners)
    data = report.as_dict()
    assert [b["channel"] for b in data["buses"]] == ["can0", "can1"]
    for bus, motors in zip(data["buses"], (N - len(shoulder), len(shoulder))):
        assert bus["boards_load"] == pytest.approx(2 * motors * 100 * frame_bits(8) / 1e6, rel=0.01)
        assert bus["daemon_load"] == pytest.approx((motors * 100 + 50) * frame_bits(8) / 1e6, rel=1e-3)
        assert bus["load"] < LOAD_BUDGET and not bus["over_budget"]
    row = next(r for r in data["ids"] if r["bus"] == "can1")
    # Every other frame 2 ms late: intervals of 12 and 8 ms.
    assert row["interval_ms"]["max"] == pytest.approx(12.0, abs=1e-6)
    assert row["interval_ms"]["p50"] in (pytest.approx(8.0, abs=1e-6), pytest.approx(12.0, abs=1e-6))
    assert not report.over_budget and "ok (budget 50 %)" in "\n".join(report.lines())


def test_a_dlc_the_profile_refuses_is_shown_and_a_daemons_frames_are_not_the_boards_load(boards):
    config = motor_board_config()
    bench = boards(config)
    bench.report([0], 0.010, 0.5, dlc=6)
    bench.report(range(1, N), 0.010, 0.5)
    bench.host_commands(range(N), 0.010, 0.5)
    data = scan(config, 1.2, bench.listeners).as_dict()
    first = [r for r in data["ids"] if r["id"] in (0x120, 0x121)]
    assert all(r["dlc"] == [6] for r in first) and data["rejected"]["wrong_length"] == 2 * 50
    assert data["rows"][0]["answered"] is False  # seen, but not readable: not an answer
    commands = [r for r in data["ids"] if r["host"]]
    assert len(commands) == N and all(r["frames_per_s"] == pytest.approx(100.0, rel=1e-3) for r in commands)
    assert data["buses"][0]["boards_load"] == pytest.approx(2 * N * 100 * frame_bits(8) / 1e6
                                                            - 2 * 100 * (frame_bits(8) - frame_bits(6)) / 1e6,
                                                            rel=1e-3)


def test_a_spring_strip_counting_the_other_way_is_named_and_the_config_that_says_so_reads_it(boards):
    """A spring reading below zero is one the host takes for slack for ever (a strip counting down, or
    from another zero): scan names it and the keys that fix it; with ``motor_board.spring_sign`` set for
    that muscle it reads the same ticks the right way round, and nothing is flagged."""
    for told in ({}, {"spring_sign": {"shoulder_back_lat": -1}}):
        data = yaml.safe_load((REPO / "configs" / "motorboard-robot.yaml").read_text())
        data["backend"]["options"].update(interface="virtual", channel="can0")
        data["backend"]["options"]["motor_board"].update(told)
        config = parse_config(data, "scan-test")
        assert config.muscle_names[3] == "shoulder_back_lat"
        bench = boards(config)
        bench.report(range(N), 0.010, 0.3, springs={3: -800, 4: -10})  # 4: a slack spring's dither
        rows = {r["name"]: r["details"] for r in scan(config, 0.6, bench.listeners).as_dict()["rows"]}
        flagged = [name for name, details in rows.items() if "below its zero" in details]
        if told:
            assert flagged == [] and "spring -800 ticks (16.0 mm" in rows["shoulder_back_lat"]
        else:
            assert flagged == ["shoulder_back_lat"] and "motor_board.spring_sign" in rows["shoulder_back_lat"]


def test_a_timestamp_that_steps_back_is_counted_but_makes_no_interval():
    """A bus clock that jumps back (an adapter resynchronising) must not give negative intervals."""
    from drivers.scan import Traffic

    traffic = Traffic()
    for t in (10.000, 10.001, 3.0, 10.002, 10.003):
        traffic.add(can.Message(arbitration_id=0x120, data=bytes(8), timestamp=t))
    assert traffic.frames == 5 and traffic.intervals_s == pytest.approx([0.001, 0.001, 0.001])
    assert traffic.per_s(1.0) == pytest.approx(1000.0)


@pytest.mark.realtime  # it listens on the wall clock (what it checks does not depend on it)
def test_myod_scan_json_from_a_second_process_names_what_is_missing(tmp_path):
    """The command itself, as a script runs it: one JSON object on stdout, exit 1 with nothing answering
    (python-can's virtual bus of another process carries nothing)."""
    import subprocess

    from conftest import MYOD

    data = yaml.safe_load((REPO / "configs" / "motorboard-robot.yaml").read_text())
    data["backend"]["options"].update(interface="virtual", channel=f"scan-cli-{time.monotonic_ns()}")
    path = tmp_path / "scan.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = subprocess.run(MYOD + ["scan", "--config", str(path), "--listen", "1.2", "--json"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    report = json.loads(proc.stdout)
    assert report["profile"] == "motor-board" and len(report["missing"]) == N and report["ids"] == []
    assert report["buses"][0]["boards_load"] == 0.0 and report["buses"][0]["daemon_load"] > 0
    assert "missing:" in proc.stderr


def test_scan_lists_the_boards_of_myods_own_protocol_and_their_muscles(default_data):
    """Boards speaking myod's protocol (configs/myoarm.dbc; here the sim-can backend's emulated boards):
    every board's heartbeat and every muscle's status answer, in the rows scan prints and its JSON."""
    from myod.control.loop import ControlLoop
    from myod.registry import create_backend

    config = parse_config(default_data)
    backend = create_backend(config)
    try:
        listener = CanTransport(can.Bus(interface="virtual", channel=backend.emulator.bus.channel_id),
                                channel_name="can0")
        ControlLoop(config, backend).run(duration_s=1.5, lockstep=True)  # heartbeats come once a second
        robot = dict(default_data, backend={"name": "can", "options": {"interface": "virtual", "channel": "can0"}},
                     muscles=[{**m, "calibration": {"length_min_m": -0.012, "length_max_m": 0.012,
                                                    "spring_max_m": 0.05}} for m in default_data["muscles"]])
        report = scan(parse_config(robot), listen_s=0.05, transports=[listener])
    finally:
        backend.close()
    rows = {row["name"]: row for row in report.rows}
    assert {f"board {b}" for b in range(3)} <= set(rows)
    assert all(row["answered"] for row in report.rows), [r for r in report.rows if not r["answered"]]
    assert "state " in rows["board 0"]["details"] and "position " in rows["biceps"]["details"]
    assert report.missing == []


@pytest.mark.realtime
def test_scan_with_no_socketcand_server_waits_as_long_as_it_was_asked_to_listen_and_says_what_to_start(tmp_path):
    """Nothing at the config's TCP address: scan waits its --listen time for the server, not the daemon's 30 s
    bring-up, and its one line says what to start or set."""
    import subprocess

    from conftest import MYOD, free_port

    data = yaml.safe_load((REPO / "configs" / "motorboard-tcp.yaml").read_text())
    port = free_port()
    data["backend"]["options"]["bus_kwargs"]["port"] = port
    path = tmp_path / "scan.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = subprocess.run(MYOD + ["scan", "--config", str(path), "--listen", "1.5"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1, proc.stderr
    said = [line for line in proc.stderr.splitlines() if "cannot reach the robot" in line]
    assert said and f"no CAN server (socketcand) at 127.0.0.1:{port} within 1.5 s" in said[0], proc.stderr
    assert "myod sim --listen HOST:PORT" in said[0] and "backend.options.bus_kwargs" in said[0]
