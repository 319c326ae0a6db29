"""The motor-board profile: the Myorobotics motor driver boards' public CAN API, driven through the real
driver (host-side position loops) against emulated DC-motor boards; its DBC; and the guard that stops
the motors when the daemon dies (these boards have no timeout)."""

from __future__ import annotations

import signal
import struct
import subprocess
import sys
import time

import can
import cantools
import numpy as np
import pytest
import yaml

from conftest import MYOD, REPO, VirtualClock, free_port, summary_of, wait_for_port
from drivers.motorboard import MotorBoardOptions, motor_board_dbc, motor_ids, profile_protocol
from drivers.protocol import FrameError
from myod.registry import create_backend
from myod.config import ConfigError, load_config, parse_config
from myod.backend import Command
from myod.control.loop import ControlLoop

SIM = REPO / "configs" / "motorboard-sim.yaml"
TCP = REPO / "configs" / "motorboard-tcp.yaml"


def sim_data() -> dict:
    return yaml.safe_load(SIM.read_text())


def test_frames_are_the_apis_little_endian_structs():
    """Duty as float32 at bytes 0-3; omega float32 + position int32; current, spring int16 + 2 x uint16."""
    config = load_config(SIM)
    protocol = profile_protocol(config, MotorBoardOptions())
    msg = protocol.encode("MotorCommand", 2, DutyCycle=-1500.0, Unused=0.0)
    assert msg.arbitration_id == 0x112 and bytes(msg.data) == struct.pack("<ff", -1500.0, 0.0)
    status = protocol.decode(can.Message(arbitration_id=0x124, data=struct.pack("<fi", 3.5, -4242), is_extended_id=False))
    assert status.kind == "MotorStatus" and status.node == 2 and status.signals == {"Omega": 3.5, "Position": -4242}
    aux = protocol.decode(can.Message(arbitration_id=0x125, data=struct.pack("<hhHH", -120, 800, 0, 0),
                                      is_extended_id=False))
    assert aux.kind == "MotorAux" and aux.signals["Current"] == -120 and aux.signals["Spring"] == 800
    with pytest.raises(FrameError, match="out_of_range"):  # a NaN omega is never used
        protocol.decode(can.Message(arbitration_id=0x124, data=struct.pack("<fi", float("nan"), 0), is_extended_id=False))
    with pytest.raises(FrameError, match="wrong_length"):
        protocol.decode(can.Message(arbitration_id=0x124, data=b"\x00" * 5, is_extended_id=False))


def test_the_shipped_dbc_is_the_one_myod_dbc_writes(tmp_path):
    out = tmp_path / "mine.dbc"
    proc = subprocess.run(MYOD + ["dbc", "--config", str(SIM), "--out", str(out)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == (REPO / "configs" / "motorboard-example.dbc").read_text()
    db = cantools.database.load_file(str(out))
    assert db.get_message_by_frame_id(0x110).get_signal_by_name("DutyCycle").is_float


def test_ids_from_the_config_and_clashes_refused():
    data = sim_data()
    data["backend"]["options"]["motor_board"]["ids"] = {"biceps": {"command": 0x300, "status": 0x310}}
    config = parse_config(data)
    ids = motor_ids(config, config.backend_options().motor_board)
    assert (ids[8].command, ids[8].status) == (0x300, 0x310) and ids[0].command == 0x110
    assert "BO_ 784 MotorStatus_M8" in motor_board_dbc(config.muscle_names, ids)
    data["backend"]["options"]["motor_board"]["ids"] = {"biceps": {"command": 0x121, "status": 0x310}}
    with pytest.raises(ConfigError, match="biceps's command ID 0x121 is also shoulder_front's status \\+ 1"):
        parse_config(data)
    data["backend"]["options"]["motor_board"]["ids"] = {"bicep": {"command": 0x300, "status": 0x310}}
    with pytest.raises(ConfigError, match="motor_board.ids.bicep: no such muscle"):
        parse_config(data)


def run_lockstep(config, seconds: float):
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    loop.run(duration_s=seconds, lockstep=True)
    return loop, backend


@pytest.mark.slow
def test_dep_drives_the_arm_through_duty_cycles():
    """The free arm through the motor-board API: it moves, no tendon at zero tension, no dislocation, the
    inner loop tracks within millimetres and is rarely at the duty limit."""
    loop, backend = run_lockstep(load_config(SIM), 20.0)
    try:
        health = backend.health()
        assert loop.supervisor.state.value == "RUNNING" and loop.stats.invalid_cycles == 0
        assert loop.stats.motion_amplitude > 0.2
        assert loop.stats.slack_fraction < 0.01 and backend.ground_truth()["dislocations"] == 0
        rms, worst = health["tracking_error_mm_rms_max"]
        assert rms < 1.25 and health["duty_saturation_fraction"] < 0.1, health  # 1.0 mm measured
        assert health["sample_age_ms_p50_p99"] is not None
    finally:
        backend.close()
    assert np.all(backend.emulator.duty == 0.0)  # close sent duty 0 to every motor


def test_lockstep_is_deterministic():
    """The arm's trajectory and every frame the host sends (duties, heartbeats: their timing follows the
    simulator's clock in lockstep, not how fast this machine runs)."""
    def trajectory():
        backend = create_backend(load_config(SIM))
        sent = []
        real_send = backend.transport.bus.send
        backend.transport.bus.send = lambda msg, timeout=None: (sent.append((msg.arbitration_id, bytes(msg.data))),
                                                                 real_send(msg, timeout))[1]
        loop, xs = ControlLoop(backend.config, backend), []
        loop.run(duration_s=3.0, lockstep=True, on_cycle=lambda c: xs.append(c.measurement.x.copy()))
        backend.close()
        return np.array(xs), sent

    (first, sent_first), (second, sent_second) = trajectory(), trajectory()
    assert np.array_equal(first, second)
    assert len(sent_first) > 11 * 300 and sent_first == sent_second


def test_estop_means_duty_zero_until_cleared():
    loop, backend = run_lockstep(load_config(SIM), 4.0)
    try:
        loop.command("estop")
        backend.emulator.process()  # the E-stop's own frames, before any cycle: duty 0 at once
        assert np.all(backend.emulator.duty == 0.0)
        loop.run(duration_s=0.5, lockstep=True)
        assert np.all(backend.emulator.duty == 0.0) and backend.health()["estopped"]
        loop.command("clear_fault")
        loop.command("resume")
        loop.run(duration_s=0.5, lockstep=True)
        assert np.any(backend.emulator.duty != 0.0)
    finally:
        backend.close()


def test_a_stalled_motor_is_named_and_the_arm_held():
    loop, backend = run_lockstep(load_config(SIM), 4.0)
    try:
        biceps = loop.config.muscle_names.index("biceps")
        backend.emulator.stalled.add(biceps)
        loop.command("hold")  # a set point far from where the stalled motor is
        loop.watchdog._last[biceps] = 0.9
        loop.command("resume")
        for _ in range(300):
            loop.step()
            if loop.supervisor.state.value == "SAFE_HOLD":
                break
        assert loop.supervisor.state.value == "SAFE_HOLD"
        assert "motor of biceps does not move when driven" in loop.supervisor.reason
        # Cleared with the motor still stuck: the watch starts over and trips again, after stall_s again.
        loop.command("clear_fault")
        loop.watchdog._last[biceps] = 0.9
        loop.command("resume")
        stall_cycles = round(backend.options.stall_s / loop.period_s)
        states = [loop.step() and loop.supervisor.state.value for _ in range(3 * stall_cycles)]
        assert "SAFE_HOLD" in states and states.index("SAFE_HOLD") >= stall_cycles - 1, states
        assert "motor of biceps does not move when driven" in loop.supervisor.reason  # the stall, again
    finally:
        backend.close()


@pytest.mark.parametrize("stalled", [True, False])
def test_a_stall_inside_the_range_is_found_and_a_free_motor_never_stalls(stalled):
    """Held (PAUSED) with the biceps' set point 80 % of its half range (9.6 mm) from where the motor is: stuck, it
    trips within stall_s and a little; free, it gets there and nothing trips (the control)."""
    loop, backend = run_lockstep(load_config(SIM), 4.0)
    try:
        biceps = loop.config.muscle_names.index("biceps")
        if stalled:
            backend.emulator.stalled.add(biceps)
        loop.command("hold")
        here = loop.step().measurement.l[biceps]
        goal = here - 0.8 if here > 0 else here + 0.8  # inside the range
        loop.watchdog._last[biceps] = goal
        cycles = round(1.5 * backend.options.stall_s / loop.period_s) + 20
        states = [loop.step() and loop.supervisor.state.value for _ in range(cycles)]
        if stalled:
            assert states[-1] == "SAFE_HOLD" and "motor of biceps does not move" in loop.supervisor.reason
        else:
            assert set(states) == {"PAUSED"} and abs(loop.step().measurement.l[biceps] - goal) < 0.05
    finally:
        backend.close()


def test_a_silent_motor_board_makes_its_muscle_invalid_and_trips():
    loop, backend = run_lockstep(load_config(SIM), 3.0)
    try:
        backend.emulator.unplugged.add(2)
        loop.run(duration_s=1.0, lockstep=True)
        assert loop.supervisor.state.value == "SAFE_HOLD" and "shoulder_lat" in loop.supervisor.reason
    finally:
        backend.close()


def test_a_silent_motor_is_trusted_for_exactly_stale_after_cycles_more_and_only_it():
    """Unplugged: its last status (sent the cycle before) and stale_after_cycles more cycles, then
    invalid; every other muscle stays valid, and every stale cycle is counted."""
    loop, backend = run_lockstep(load_config(SIM), 1.0)
    try:
        before = backend.health()["counters"].get("stale_cycles", 0)
        backend.emulator.unplugged.add(2)
        measurements = [loop.step().measurement for _ in range(12)]
        valid, times = np.array([m.valid for m in measurements]), np.array([m.time for m in measurements])
        assert np.diff(times) == pytest.approx(np.full(11, loop.period_s))  # stamped with the robot's clock
        limit = backend.stale_after_cycles
        assert valid[:, 2].tolist() == [True] * (limit + 1) + [False] * (11 - limit)
        assert np.delete(valid, 2, axis=1).all()
        assert backend.health()["counters"]["stale_cycles"] - before == 11 - limit
    finally:
        backend.close()


def four_buses(status_hz: float) -> dict:
    """The virtual arm's 11 boards reporting at ``status_hz``, three to a bus (two on can0): what 1 kHz needs."""
    data = yaml.safe_load(SIM.read_text())
    names = [m["name"] for m in data["muscles"]]
    data["backend"]["options"]["motor_board"].update(status_hz=status_hz, max_bus_load=0.9)
    data["backend"]["options"]["extra_buses"] = [names[3 * i:3 * i + 3]
                                                 for i in range(3)]  # (sim-motor: the muscles of each)
    return data


def steps_with_idle(loop, backend, n: int, idle: bool, unplug_after: int | None = None) -> list:
    """``n`` cycles; with ``idle``, the wait between them that real time has (frames taken in meanwhile)."""
    clock, measurements = VirtualClock(0.0), []
    for i in range(n):
        if i == unplug_after:
            backend.emulator.unplugged.add(2)
        measurements.append(loop.step().measurement)
        if idle:
            backend.idle(clock.now + loop.period_s, clock, clock.sleep)
    return measurements


@pytest.mark.parametrize("period_s", [0.001, 0.01], ids=["1-kHz", "control-rate"])
def test_frames_taken_in_between_cycles_change_nothing_the_cycle_reads(period_s):
    """Real time waits between cycles and takes the boards' frames in meanwhile (boards at 1 kHz: 22 frames a
    millisecond); the reads are bit for bit those without it, a silent motor goes stale on the same cycle,
    whether the boards report at 1 kHz or at the control rate."""
    runs = []
    for idle in (False, True):
        data = four_buses(1 / period_s)
        data["backend"]["options"]["motors"]["status_period_s"] = period_s
        config = parse_config(data)
        loop, backend = run_lockstep(config, 0.5)
        try:
            runs.append(steps_with_idle(loop, backend, 30, idle, unplug_after=10))
        finally:
            backend.close()
    for plain, waited in zip(*runs):
        assert np.array_equal(plain.l, waited.l) and np.array_equal(plain.s, waited.s)
        assert np.array_equal(plain.valid, waited.valid)
    assert not runs[1][-1].valid[2] and runs[1][10].valid[2]


def test_the_wait_between_cycles_takes_frames_in_once_a_status_period():
    config = parse_config(four_buses(1000.0))
    backend = create_backend(config)
    try:
        clock = VirtualClock(0.0)
        backend.idle(config.period_s, clock, clock.sleep)
        assert clock.now == pytest.approx(config.period_s) and clock.sleeps == 10  # 10 ms in 1 ms steps
        clock = VirtualClock(0.0)
        backend.options.status_hz = None  # boards at the control rate: the wait is one sleep
        backend.idle(config.period_s, clock, clock.sleep)
        assert clock.sleeps == 1
    finally:
        backend.close()


# -- the guard, across processes: kill -9 of the daemon -------------------------------------------------------
SECOND_BUS = ["biceps", "triceps", "biarticular"]


def tcp_config(tmp_path, port: int, two_buses: bool = False) -> str:
    data = yaml.safe_load(TCP.read_text())
    data["backend"]["options"]["bus_kwargs"]["port"] = port
    if two_buses:  # myod sim serves the second bus on the next port
        data["backend"]["options"]["extra_buses"] = [{"channel": "can1", "muscles": SECOND_BUS, "bus_kwargs": {
            "host": "127.0.0.1", "port": port + 1, "tcp_tune": True}}]
    path = tmp_path / "motor-tcp.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def two_bus_sim(tmp_path) -> str:
    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["extra_buses"] = [SECOND_BUS]
    path = tmp_path / "motor-sim-2.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


class ForeignSender:
    """Another host on the bus (a second PC, myod jog, a second guard): duty 0 to one motor, every 10 ms."""

    def __init__(self, port: int, motor: int = 3) -> None:
        import threading

        self.bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)
        protocol = profile_protocol(load_config(TCP), MotorBoardOptions())
        self.frame = protocol.encode("MotorCommand", motor, DutyCycle=0.0, Unused=0.0)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self.stop.wait(0.01):
                self.bus.send(self.frame)
                while self.bus.recv(timeout=0) is not None:
                    pass
        except (can.CanError, OSError):  # the simulator (its bus) left first
            return

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.bus.shutdown()


def kill_the_daemon(tmp_path, with_guard: bool, after_s: float = 10.0, foreign: bool = False,
                    two_buses: bool = False) -> dict:
    port = free_port()
    while two_buses and not _free(port + 1):
        port = free_port()
    sim = subprocess.Popen(MYOD + ["sim", "--config", two_bus_sim(tmp_path) if two_buses else str(SIM), "--listen",
                                   f"127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    guard = sender = None
    try:
        assert wait_for_port(port)
        config = tcp_config(tmp_path, port, two_buses)
        if foreign:
            sender = ForeignSender(port)
        if with_guard:
            guard = subprocess.Popen(MYOD + ["guard", "--config", config], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
            time.sleep(2.0)
        daemon = subprocess.Popen(MYOD + ["run", "--config", config, "--no-zenoh"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        time.sleep(7.0)  # past the soft start: the motors are driven hard
        assert daemon.poll() is None
        daemon.kill()
        daemon.wait()
        time.sleep(after_s)
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=30)
        assert sim.returncode == 0, err
    finally:
        if sender is not None:
            sender.close()
        sim.kill()
        if guard is not None:
            guard.send_signal(signal.SIGTERM)
            guard_out, guard_err = guard.communicate(timeout=30)
            guard.kill()
            assert "sending duty 0 to every motor" in guard_err, guard_err
            # 3: the simulator (its bus) left first; -15: SIGTERM came while it was exiting for that reason
            assert guard.returncode in (0, 3, -15), guard_err
            if foreign:
                assert "another sender, not taken for the daemon" in guard_err, guard_err
    return summary_of(out)


def _free(port: int) -> bool:
    import socket

    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.realtime
def test_kill_9_with_the_guard_stops_every_motor(tmp_path):
    """Behaviour, not speed: the guard takes over and keeps every motor at duty 0 (how fast it does, 54 ms
    on a quiet machine against a 100 ms target, is measured by tools/bench.py)."""
    figures = kill_the_daemon(tmp_path, with_guard=True)
    duties = yaml.safe_load(figures["duties"])
    assert all(d == 0.0 for d in duties), duties
    assert float(figures["max_command_gap_ms"]) < 2000.0, figures  # never left alone (without: the whole 10 s)
    assert int(figures["dislocations"]) == 0
    # Not asserted: every tendon taut. For up to the guard's 50 ms of silence the motors keep the duty the
    # killed daemon last sent, which can pay a tendon out to slack (seen in 2 of many runs); duty 0 then
    # holds it there. Boards without a timeout cannot promise more (docs/hardware.md).


@pytest.mark.realtime
@pytest.mark.parametrize("foreign, two_buses", [(True, False), (False, True)])
def test_kill_9_with_the_guard_stops_every_motor_whoever_else_sends_and_on_every_bus(tmp_path, foreign, two_buses):
    """The guard knows the daemon by its heartbeat: another sender commanding one motor (duty 0, every 10
    ms) does not make it take that for the daemon, and the motors of both buses are stopped."""
    figures = kill_the_daemon(tmp_path, with_guard=True, after_s=4.0, foreign=foreign, two_buses=two_buses)
    duties = yaml.safe_load(figures["duties"])
    assert len(duties) == 11 and all(d == 0.0 for d in duties), duties
    assert float(figures["max_command_gap_ms"]) < 2000.0, figures
    assert int(figures["dislocations"]) == 0


@pytest.mark.realtime
def test_kill_9_without_the_guard_leaves_the_motors_running(tmp_path):
    """The counterfactual: what the guard is for."""
    figures = kill_the_daemon(tmp_path, with_guard=False)
    duties = yaml.safe_load(figures["duties"])
    assert any(d != 0.0 for d in duties), duties
    # No command for the rest of the run (10 s; the emulator's own time, which falls behind the wall clock
    # on a busy machine: at least half of it). With the guard, duty 0 comes every 10 ms.
    assert float(figures["max_command_gap_ms"]) > 5000.0


@pytest.mark.realtime
def test_the_guard_refuses_a_config_whose_boards_hold_by_themselves(tmp_path):
    proc = subprocess.run(MYOD + ["guard", "--config", str(REPO / "configs" / "sim-tcp.yaml"), "--duration", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "myod guard watches the motor-board profile" in proc.stderr


def test_traffic_log_of_this_profile_decodes_with_its_dbc(tmp_path):
    log_path = tmp_path / "motor.log"
    proc = subprocess.run(MYOD + ["run", "--config", str(SIM), "--duration", "1", "--lockstep", "--no-zenoh",
                                  "--can-log", str(log_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(REPO / "configs" / "motorboard-example.dbc")],
                             stdin=log_path.open(), capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    assert "MotorCommand_M10(" in decoded.stdout and "MotorAux_M3(" in decoded.stdout
    assert "Unknown" not in decoded.stdout


def robot_data() -> dict:
    return yaml.safe_load((REPO / "configs" / "motorboard-robot.yaml").read_text())


def test_a_bus_layout_over_the_load_budget_is_refused_naming_a_split_that_fits():
    """The boards' status rate is the API's open question: planned from motor_board.status_hz (myod scan
    measures it), or the control rate. 11 motors at 100 Hz status: 45.2 % of one bus."""
    data = robot_data()
    parse_config(data)  # the shipped robot config fits
    data["backend"]["options"]["motor_board"]["status_hz"] = 200  # 11 x 500 frames/s + heartbeat: 75 %
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    message = str(info.value)
    assert message.startswith("backend.options.motor_board.max_bus_load:") and "can0 with 11 motors 75 %" in message
    assert "at most 7 motor(s) per bus fit: 2 buses for 11 motors (backend.options.extra_buses)" in message
    data["backend"]["options"]["extra_buses"] = [{"channel": "can1", "muscles": [
        "shoulder_back_med", "shoulder_med", "shoulder_front_med", "biceps", "triceps"]}]
    parse_config(data)  # 6 + 5: the split it named fits
    data["backend"]["options"]["motor_board"]["status_hz"] = 1000  # one motor alone is 29 %
    with pytest.raises(ConfigError, match="at most 1 motor\\(s\\) per bus fit: 11 buses for 11 motors .*more than "
                                          "the 8 buses myod drives"):
        parse_config(data)
    data["backend"]["options"]["motor_board"]["max_bus_load"] = 0.6
    with pytest.raises(ConfigError, match="at most 2 motor\\(s\\) per bus fit: 6 buses"):
        parse_config(data)
    data["backend"]["options"]["motor_board"]["max_bus_load"] = 1.5
    with pytest.raises(ConfigError, match="motor_board.max_bus_load"):
        parse_config(data)


def test_two_buses_at_200_hz_each_under_half_load():
    """11 motors fill one bus at 100 Hz (45.2 %); split over two they run at 200 Hz."""
    from drivers.protocol import frame_bits
    from myod.yaml_safe import load_yaml

    data = load_yaml(SIM.read_text())
    data["rate_hz"] = 200
    data["backend"]["options"]["motors"]["status_period_s"] = 0.005
    data["backend"]["options"]["extra_buses"] = [["shoulder_back_med", "shoulder_med", "shoulder_front_med",
                                                  "biceps", "triceps", "biarticular"]]
    config = parse_config(data)
    backend = create_backend(config)
    frames = [0, 0]
    for i, bus in enumerate(backend.emulator.buses + [t.bus for t in backend.transports]):
        real = bus.send

        def counting(msg, timeout=None, i=i % 2, real=real):
            frames[i] += 1
            return real(msg, timeout)

        bus.send = counting
    loop = ControlLoop(config, backend)
    try:
        loop.run(duration_s=5.0, lockstep=True)
        assert loop.supervisor.state.value == "RUNNING" and loop.stats.invalid_cycles == 0
        loads = [n / 5.0 * frame_bits(8) / 1e6 for n in frames]
        assert all(0.3 < load < 0.5 for load in loads), loads
        assert set(backend.health()["buses"]) == {"can0", "can1"}
    finally:
        backend.close()


@pytest.mark.parametrize("period_s, over", [(0.001, True), (0.01, False)], ids=["1-kHz", "control-rate"])
def test_the_boards_real_status_rate_is_measured_in_the_run_and_a_plan_it_breaks_is_named(period_s, over, caplog):
    """The API does not say how often a board reports; the bus plan assumes status_hz or the control rate.
    In the run the driver measures it (over its second second): boards at 1 kHz on one bus are 312.5 % of
    1 Mbit/s (11 x (100 + 2 x 1000) + 50 frames/s of 135 bits), named with the key that plans them; at the
    control rate the same line is information, not a warning."""
    import logging

    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["motors"]["status_period_s"] = period_s
    config = parse_config(data)
    backend = create_backend(config)
    try:
        with caplog.at_level(logging.INFO, logger="drivers.motorboard"):
            ControlLoop(config, backend).run(duration_s=2.2, lockstep=True)
        measured = backend.health()["status_hz_measured"]
    finally:
        backend.close()
    assert measured == pytest.approx(1 / period_s, rel=0.02)
    said = [r for r in caplog.records if "the motor boards report at" in r.getMessage()]
    assert len(said) == 1 and (said[0].levelno == logging.WARNING) == over
    if over:
        assert "can0 312 %" in said[0].getMessage() or "can0 313 %" in said[0].getMessage()
        assert "motor_board.status_hz: 1000" in said[0].getMessage()


def test_bus_assignment_and_sample_rate_are_checked():
    from myod.yaml_safe import load_yaml

    data = load_yaml(SIM.read_text())
    data["backend"]["options"]["extra_buses"] = [["biceps", "bicep"], ["biceps"]]
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    assert "extra_buses[0].muscles: no such muscle 'bicep'" in str(info.value)
    assert "extra_buses[1].muscles: biceps is on another bus already" in str(info.value)
    data = load_yaml(SIM.read_text())
    data["rate_hz"] = 200
    with pytest.raises(ConfigError, match="status_period_s: 0.01 s is longer than the control period"):
        parse_config(data)


@pytest.mark.realtime
def test_the_can_backend_drives_motor_boards_on_two_interfaces_in_real_time(tmp_path):
    """The hardware path (backend can, profile motor-board, extra_buses) against emulated boards on two
    python-can virtual channels, run in real time by a thread as `myod sim` runs them."""
    import threading

    from myod.yaml_safe import load_yaml
    from sim_backend.backend import VirtualArmSetup
    from sim_backend.sim_motor import build_emulator

    second = ["shoulder_back_med", "shoulder_med", "shoulder_front_med", "biceps", "triceps", "biarticular"]
    sim_config = load_config(SIM)
    setup = VirtualArmSetup(sim_config, sim_config.backend_options())
    names = [f"mb-two-{time.monotonic_ns()}-{i}" for i in range(2)]
    board_buses = [can.Bus(interface="virtual", channel=n, receive_own_messages=False) for n in names]
    bus_of = [1 if m in second else 0 for m in sim_config.muscle_names]
    emulator = build_emulator(sim_config, sim_config.backend_options(), setup, board_buses,
                              profile_protocol(sim_config, MotorBoardOptions()), bus_of)
    stop = threading.Event()
    behind_s = [0.0]

    def boards() -> None:
        """1 ms ticks on absolute deadlines, as `myod sim` runs them; how far the boards fell behind."""
        deadline = time.monotonic()
        while not stop.is_set():
            emulator.advance(0.001)
            deadline += 0.001
            delay = deadline - time.monotonic()
            behind_s[0] = max(behind_s[0], -delay)
            time.sleep(max(0.0, delay))

    data = load_yaml(TCP.read_text())
    options = data["backend"]["options"]
    options.update(interface="virtual", channel=names[0], bus_kwargs={},
                   extra_buses=[{"channel": names[1], "muscles": second}])
    thread = threading.Thread(target=boards, daemon=True)
    thread.start()
    try:
        config = parse_config(data)
        backend = create_backend(config)
        loop = ControlLoop(config, backend)
        try:
            loop.run(duration_s=2.0)
            health = backend.health()
            # On a busy machine the emulated boards (a thread of this process) may fall behind real time:
            # their arm moves in slow motion, samples come late, and a motor whose current stays at the
            # driver's limit for 0.2 s of the host's time is latched. The host side is right to do so;
            # the boards are what cannot keep up, and only then may a cycle be invalid.
            assert loop.stats.invalid_cycles == 0 or behind_s[0] > 0.02, (behind_s, health)
            assert loop.stats.controlled_steps > 0, health
            assert set(backend.health()["buses"]) == set(names)
            assert np.any(emulator.duty[np.array(bus_of) == 1] != 0) and np.any(emulator.duty[np.array(bus_of) == 0] != 0)
        finally:
            backend.close()
        time.sleep(0.05)
        assert np.all(emulator.duty == 0.0)  # duty 0 on both buses at close
    finally:
        stop.set()
        thread.join(timeout=5)
        for bus in board_buses:
            bus.shutdown()


def test_the_host_loop_never_pays_out_a_tendon_below_the_tension_floor():
    """These boards cannot hold a tension themselves: the host loop must not lengthen a slack tendon,
    whatever the set point asks."""
    from myod.backend import Command

    config = load_config(SIM)
    backend = create_backend(config)
    try:
        backend.read()
        k = config.muscle_names.index("triceps")
        setpoint = np.zeros(len(config.muscles))
        setpoint[k] = 1.0  # as long as the calibration allows: a large lengthening error
        backend._ticks[k] = 0  # the spring reads slack
        backend.duty[:] = 0.0
        backend.write(Command(setpoint))
        lengthening = backend.duty[k] * backend.mechanics.direction[k]
        assert lengthening <= 0.0
        backend._ticks[k] = 750  # 15 mm: at pretension
        backend.duty[:] = 0.0
        backend.write(Command(setpoint))
        assert backend.duty[k] * backend.mechanics.direction[k] > 0.0  # the same request, now allowed
    finally:
        backend.close()


def test_the_guard_with_its_defaults_stops_motors_whose_daemon_never_came_on_their_own_ids():
    """As ``myod guard`` starts it (default silence and repeat), on a config whose boards have IDs of
    their own: a daemon that never sends is a silence too, and the zeros go to those IDs."""
    import can

    from drivers.guard import Guard
    from drivers.transport import CanTransport

    data = yaml.safe_load(TCP.read_text())
    data["backend"]["options"].setdefault("motor_board", {})["command_base"] = 0x300
    data["backend"]["options"]["motor_board"]["status_base"] = 0x340
    config = parse_config(data)
    channel = f"guard-{time.monotonic_ns()}"
    board = can.Bus(interface="virtual", channel=channel)
    guard = Guard(config, CanTransport(can.Bus(interface="virtual", channel=channel)))
    try:
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            guard.poll()
            time.sleep(0.002)
        ids = []
        while (msg := board.recv(timeout=0)) is not None:
            ids.append(msg.arbitration_id)
        assert guard.stopping_motors and set(ids) == {0x300 + k for k in range(len(config.muscles))}
        assert len(ids) >= 5 * len(config.muscles)  # repeated every 10 ms, not once
    finally:
        board.shutdown()
        guard.transport.bus.shutdown()


def test_duty_stays_within_its_limit_and_a_disconnected_motor_is_never_driven():
    """A controller jumping between the ends of the range: every duty the boards receive stays within
    duty_limit; and the motor of a disconnected muscle gets duty 0 whatever happens (that arm trips, a
    shoulder muscle short)."""
    for disconnected in (None, 3):
        data = sim_data()
        data["backend"]["options"]["motor_board"]["duty_limit"] = 2500  # below what the boards accept (4000)
        if disconnected is not None:
            data["muscles"][disconnected]["connected"] = False
        config = parse_config(data)
        backend = create_backend(config)
        try:
            loop = ControlLoop(config, backend)
            loop.run(duration_s=3.5, lockstep=True)  # past the soft start
            loop.source = lambda x, m: np.where(np.arange(len(x)) % 2 == (loop.stats.steps // 20) % 2, 1.0, -1.0)
            duties, received = [], backend.emulator.commands_received
            loop.run(duration_s=2.0, lockstep=True, on_cycle=lambda c: duties.append(backend.emulator.duty.copy()))
            # Every command a valid frame the boards take, the disconnected motor's (a plain 0) too.
            assert backend.emulator.commands_received - received == len(duties) * len(config.muscles)
            duties, limit = np.array(duties), backend.options.duty_limit
            assert np.abs(duties).max() <= limit + 1e-9
            if disconnected is None:
                assert duties.max() >= 0.9 * limit and duties.min() <= -0.9 * limit  # driven hard both ways
            else:
                assert np.all(duties[:, disconnected] == 0.0)
        finally:
            backend.close()


def test_an_implausible_motor_position_makes_its_muscle_invalid_on_this_profile_too():
    loop, backend = run_lockstep(load_config(SIM), 1.0)
    try:
        margin = backend.max_length_excursion - 1.0
        c = backend.calibration
        c.centre_m[0] = 0.006  # a robot's calibration is rarely centred on the encoder's zero (the sim's is)
        for where, plausible in ((1.0 + 0.8 * margin, True), (1.0 + 1.2 * margin, False),
                                 (-1.0 - c.reach - 0.8 * margin, True), (-1.0 - c.reach - 1.2 * margin, False)):
            backend._board_counts[0] = backend.mechanics.counts(np.full(11, c.centre_m[0] + where * c.half_range_m[0]))[0]
            backend._seen[:] = backend._cycle + 1  # as if every status frame had just come
            assert bool(backend.read().valid[0]) is plausible, where
            assert not backend.latches.latched.any()  # an overshoot: not for DEP, but no sensor fault
        # A whole range beyond that no motor can be: its encoder is wrong; that motor alone is latched.
        backend._board_counts[0] = backend.mechanics.counts(np.full(11, c.centre_m[0] + 4.0 * c.half_range_m[0]))[0]
        backend._seen[:] = backend._cycle + 1
        assert not backend.read().valid[0]
        assert backend.latches.latched.tolist() == [True] + [False] * 10
        assert "far outside the calibrated range" in backend.latches.reasons[0]
        backend.write(Command(np.zeros(11)))
        assert backend.duty[0] == 0.0
    finally:
        backend.close()


@pytest.mark.parametrize("omega", [200_000, -200_000])
def test_a_status_beyond_its_dbc_range_on_either_side_is_refused(omega):
    """32-bit signals can carry values far beyond their DBC range: an Omega of 200000 counts/ms from a
    board (a bit error, a firmware bug) is refused as out of range, above as below."""
    config = load_config(SIM)
    protocol = profile_protocol(config, config.backend_options().motor_board or MotorBoardOptions())
    good = protocol.encode("MotorStatus", 0, Omega=100, Position=12345)
    assert protocol.decode(good).signals["Omega"] == 100
    bad = protocol.encode("MotorStatus", 0, checked=False, Omega=omega, Position=12345)
    with pytest.raises(FrameError) as info:
        protocol.decode(bad)
    assert info.value.reason == "out_of_range"
    import can

    short = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:4]), dlc=8, is_extended_id=False,
                        check=False)  # says 8 bytes, carries 4
    with pytest.raises(FrameError) as info:
        protocol.decode(short)
    assert info.value.reason == "wrong_length"


def test_an_id_of_exactly_11_bits_is_accepted_and_one_more_refused():
    data = sim_data()
    data["backend"]["options"]["motor_board"]["ids"] = {"biceps": {"command": 0x7FF, "status": 0x300}}
    assert motor_ids(parse_config(data), parse_config(data).backend_options().motor_board)[8].command == 0x7FF
    data["backend"]["options"]["motor_board"]["ids"] = {}
    data["backend"]["options"]["motor_board"]["command_base"] = 0x7FF - 10  # the 11th muscle at 0x7FF
    parse_config(data)
    data["backend"]["options"]["motor_board"]["command_base"] = 0x7FF - 9  # ... at 0x800
    with pytest.raises(ConfigError, match="beyond 11 bits"):
        parse_config(data)


def test_sample_ages_have_a_known_answer_the_time_a_frame_waited():
    """The status frames of a cycle left the emulated boards at the end of the last cycle (advance); held back
    50 ms before the next read, the newest is at least that old at the read, and older still at the command;
    with no new frame in a cycle nothing is counted (an age is never made up)."""
    config = load_config(SIM)
    loop, backend = run_lockstep(config, 0.5)
    try:
        backend.sample_ages.clear()
        backend.command_ages.clear()
        time.sleep(0.05)
        loop.step()
        assert len(backend.sample_ages) == len(backend.command_ages) == 1
        assert backend.sample_ages[0] >= 0.05 and backend.command_ages[0] >= backend.sample_ages[0]
        backend.emulator.unplugged.update(range(len(config.muscles)))
        loop.step()  # (the frames of the cycle before)
        loop.step()
        assert len(backend.sample_ages) == 2
    finally:
        backend.close()
