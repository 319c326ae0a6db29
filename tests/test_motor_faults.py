"""The motor-board profile's per-motor safety (``drivers.motor_safety``): a motor whose readings are bad,
or that does not move when driven, gets duty 0 within a cycle and keeps it until clear_fault, named with
its reason, while the other motors hold at pretension. Each fault is injected into the emulated boards
(``sim_backend.motorboards.InjectedFault``, ``myod sim --fault``) while DEP drives the arm, and every
run is compared with its control, the same run without the fault."""

from __future__ import annotations

import logging
import signal
import subprocess
import time
from contextlib import contextmanager

import can
import numpy as np
import pytest
import yaml

from conftest import MYOD, REPO, VirtualClock, free_port, summary_of, wait_for_port
from drivers.motor_safety import MotorLatches
from drivers.motorboard import DUTY_MAX, MotorBoardOptions
from myod.config import ConfigError, load_config, parse_config
from myod.control.loop import ControlLoop
from myod.registry import create_backend
from sim_backend.motorboards import InjectedFault

SIM = REPO / "configs" / "motorboard-sim.yaml"
TCP = REPO / "configs" / "motorboard-tcp.yaml"
FULL_SCALE_MM = 50.0  # the configs' spring_max_m
FAULT_AT_S, FAULT_FOR_S = 6.0, 6.0  # after the soft start: DEP drives the arm hard


def run_with(kind: str | None, muscle: str = "biceps"):
    config = load_config(SIM)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    k = config.muscle_names.index(muscle)
    if kind is not None:
        backend.emulator.injected.append(InjectedFault(k, kind, FAULT_AT_S, FAULT_FOR_S))
    states, last = [], []
    try:
        loop.run(duration_s=FAULT_AT_S + FAULT_FOR_S, lockstep=True,
                 on_cycle=lambda c: _keep(c, states, last))
    finally:
        backend.close()
    loop.last_cycle = last[0]
    return loop, backend, states


def _keep(cycle, states, last) -> None:
    states.append(cycle.state)
    last[:] = [cycle]


REASONS = {"silent": "sends no status", "encoder_jump": "reports an encoder jump", "omega_inf": "status frame myod "
           "rejects", "encoder_frozen": "does not move when driven", "stalled": "does not move when driven"}


@pytest.mark.parametrize("kind", InjectedFault.KINDS)
def test_a_faulty_motor_is_stopped_named_and_alone(kind):
    loop, backend, states = run_with(kind)
    report = backend.emulator.injected[0].report()
    assert report["max_duty_after_0_5_s"] <= 0.01 * DUTY_MAX, report
    low, high = report["spring_mm"]
    assert 0.0 <= low and high <= FULL_SCALE_MM, report
    latched = backend.health()["latched_motors"]
    assert list(latched) == ["biceps"], latched  # that motor, and no other
    assert REASONS[kind] in latched["biceps"], latched  # for the right reason
    assert not loop.last_cycle.measurement.valid[8]  # and its readings are never used again
    assert loop.supervisor.state.value == "SAFE_HOLD" and "motor of biceps" in loop.supervisor.reason
    assert "duty 0 until clear_fault" in loop.supervisor.reason
    assert backend.ground_truth()["dislocations"] == 0
    # The others hold, driven home to pretension (the reflex may keep the biarticular shorter): none is
    # slack at the end, and the shoulder's eight are home.
    others = [i for i in range(11) if i != 8]
    assert (loop.last_cycle.measurement.s[others] > loop.watchdog.slack_level).all()
    assert np.abs(loop.watchdog.last[:8]).max() < 0.05


def test_the_control_run_latches_nothing():
    """The same 12 s without a fault: DEP drives every motor hard (the stall rule's moderate duty is
    reached every second) and no motor is latched, nothing trips."""
    loop, backend, states = run_with(None)
    assert set(states[-100:]) == {"RUNNING"} and backend.health()["latched_motors"] == {}
    assert loop.stats.motion_amplitude > 0.2
    assert backend.health()["duty_saturation_fraction"] > 0  # the duty rules were exercised, not idle


def wired(motors: dict, seconds: float, muscle: str = "biceps", told: dict | None = None):
    """A lockstep run whose emulated boards count as ``motors`` says (encoder_sign, spring_sign, ...), the
    host told ``told`` (``motor_board``'s same keys): per cycle the muscle's |duty|, whether it is latched,
    and its true spring (metres)."""
    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["motors"].update(motors)
    data["backend"]["options"]["motor_board"].update(told or {})
    config = parse_config(data, "wired")
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    k = config.muscle_names.index(muscle)
    trace = []
    try:
        loop.run(duration_s=seconds, lockstep=True, on_cycle=lambda c: trace.append(
            (c.measurement.time, abs(backend.emulator.duty[k]), bool(backend.latches.latched[k]),
             float(backend.setup.arm.spring_deflection()[backend.setup.order][k]))))
    finally:
        backend.close()
    return loop, backend, np.array(trace)


@pytest.mark.parametrize("board, told", [({"encoder_sign": {"biceps": -1}}, {}),
                                         ({}, {"encoder_sign": {"biceps": -1}}),
                                         ({"duty_sign": {"biceps": -1}}, {}),
                                         ({"duty_sign": {"biceps": -1}}, {"direction": {"biceps": -1}})],
                         ids=["board-reversed", "config-wrong", "leads-swapped", "leads-swapped-half-told"])
def test_a_motor_whose_encoder_counts_against_its_duty_is_stopped_within_50_ms(board, told):
    """Motor leads (or the encoder) reversed, or the config's encoder_sign wrong for a board that counts
    the host's way, or swapped leads told only as a direction (swapped leads turn the encoder too): to the
    host a positive duty makes the encoder count down, and its loop would push ever harder the wrong way. The runaway rule stops it within 50 ms of its first push (its first 20 ms not
    judged), long before the stall rule would (stall_s at the end of its travel); the control is
    test_the_control_run_latches_nothing."""
    loop, backend, trace = wired(board, 3.0, told=told)
    pushed = np.flatnonzero(trace[:, 1] >= MotorBoardOptions().stall_duty)
    latched = np.flatnonzero(trace[:, 2])
    assert len(pushed) and len(latched)
    assert 0 < trace[latched[0], 0] - trace[pushed[0], 0] <= 0.050 + 1e-9
    assert "moves against its duty" in backend.health()["latched_motors"]["biceps"]
    assert list(backend.health()["latched_motors"]) == ["biceps"]
    # Stopped before it did harm: its true spring never beyond where the control run's springs go.
    assert trace[:, 3].max() < 0.020 and backend.ground_truth()["dislocations"] == 0
    assert trace[latched[0] + 1:, 1].max() == 0.0  # and duty 0 from then on


REVERSED_SPRING = {"spring_sign": {"biceps": -1}, "spring_offset_ticks": {"biceps": 500}}


def test_boards_that_count_their_own_way_run_as_the_control_when_the_config_says_how():
    """The API leaves the encoder's sign against the duty's, and the spring strip's sign and zero, to the
    board: told per muscle (``motor_board.encoder_sign``, ``spring_sign``, ``spring_offset_ticks``), the
    host sees exactly what it sees from boards that count its way, so the run is the control's, bit for
    bit: each alone and all together."""
    def run(motors: dict) -> tuple:
        loop, backend, trace = wired(motors, 3.0, told=motors)
        return (loop.supervisor.state.name, backend.health()["latched_motors"], loop.stats.motion_amplitude,
                trace[:, 3].tolist(), backend.ground_truth()["dislocations"])

    control = run({})
    assert control[0] == "RUNNING" and control[1] == {} and control[4] == 0
    for wiring in ({"encoder_sign": {"biceps": -1}}, REVERSED_SPRING, {"encoder_sign": {"biceps": -1}, **REVERSED_SPRING}):
        assert run(wiring) == control, wiring


@pytest.mark.parametrize("board", [REVERSED_SPRING, {"spring_sign": {"biceps": -1}},
                                   {"spring_offset_ticks": {"biceps": -2000}}, {"spring_offset_ticks": {"biceps": 3000}}],
                         ids=["reversed-and-offset", "reversed", "zero-40mm-low", "zero-60mm-high"])
def test_a_spring_read_where_no_spring_can_be_latches_its_motor_before_it_is_driven(board):
    """A spring counting the other way, or from another zero, the host not told: read through the
    config, the biceps' spring is below its zero (a compressed spring would look slack, and the reflex
    wind it in for ever) or beyond its full scale. Latched on the first reading, duty 0 from the start,
    alone; its true spring never beyond where it started (the control run: test_the_control_run_latches_nothing)."""
    loop, backend, trace = wired(board, 2.0)
    assert trace[0, 2] and trace[:, 1].max() == 0.0
    assert list(backend.health()["latched_motors"]) == ["biceps"]
    assert "where no spring can be" in backend.health()["latched_motors"]["biceps"]
    assert trace[:, 3].max() <= trace[0, 3] + 1e-4 and backend.ground_truth()["dislocations"] == 0


def test_the_emulated_boards_sensor_options_name_the_muscle_and_a_refused_status_says_why():
    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["motors"]["spring_sign"] = {"bicep": -1}
    with pytest.raises(ConfigError, match="backend.options.motors.spring_sign.bicep: no such muscle"):
        parse_config(data, "bad")
    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["motor_board"]["spring_offset_ticks"] = {"bicep": 500}  # the host's table too
    with pytest.raises(ConfigError, match="backend.options.motor_board.spring_offset_ticks.bicep: no such muscle"):
        parse_config(data, "bad")
    data = yaml.safe_load(SIM.read_text())
    data["backend"]["options"]["motors"]["status_dlc"] = 6  # boards sending short status frames
    data["backend"]["options"]["bringup_timeout_s"] = 0.5
    with pytest.raises(ConnectionError, match="refused: the motor of shoulder_front sent a status frame myod "
                                              "rejects \\(wrong_length: MotorStatus_M0 has 6 bytes, expected 8\\)"):
        create_backend(parse_config(data, "short"))


def test_a_latch_survives_the_faults_end_until_clear_fault_and_comes_back_if_it_persists():
    config = load_config(SIM)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    try:
        backend.emulator.injected.append(InjectedFault(8, "silent", 4.0, 1.0))
        loop.run(duration_s=7.0, lockstep=True)  # the board talks again from 5 s on
        assert backend.latches.latched[8] and backend.duty[8] == 0.0
        assert loop.supervisor.state.value == "SAFE_HOLD"
        loop.command("clear_fault")
        loop.command("resume")
        loop.run(duration_s=2.0, lockstep=True)
        assert not backend.latches.latched.any() and loop.supervisor.state.value == "RUNNING"
        backend.emulator.unplugged.add(8)  # silent for good: cleared, it latches again at once
        loop.run(duration_s=0.2, lockstep=True)
        loop.command("clear_fault")
        loop.run(duration_s=0.1, lockstep=True)
        assert backend.latches.latched[8] and "sends no status" in backend.latches.reasons[8]
    finally:
        backend.close()


def test_the_floor_and_ceiling_stop_a_motor_at_once_whatever_its_encoder_says():
    """A spring above the over-tension level: a motor winding that tendon in at full duty gets duty 0 in
    the same cycle (not 1000 less per cycle), whatever the set point asks; a spring below the release
    level: a motor paying it out likewise. The control: a spring in between is slewed as usual."""
    config = load_config(SIM)
    backend = create_backend(config)
    try:
        backend.read()
        k, direction = 8, backend.mechanics.direction[8]
        from myod.backend import Command

        for spring_m, previous, wanted, expect_zero in ((0.049, -4000.0, -1.0, True), (0.001, 4000.0, 1.0, True),
                                                       (0.02, -4000.0, -1.0, False)):
            backend._ticks[k] = spring_m / backend.mechanics.spring_m_per_tick
            backend.duty[k] = previous * direction  # winding in (-) or paying out (+) at full duty
            setpoint = np.zeros(11)
            setpoint[k] = wanted
            backend.write(Command(setpoint))
            assert bool(backend.duty[k] == 0.0) is expect_zero, (spring_m, backend.duty[k])
    finally:
        backend.close()


def test_another_sender_on_the_bus_is_reported_and_holds_the_arm():
    """Motor commands the daemon did not send (a second host, myod jog, a guard): SAFE_HOLD naming the bus
    and the motor, for as long as they come; gone, clear_fault clears it. The control: a clean run."""
    from drivers.motorboard import profile_protocol

    config = load_config(SIM)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    try:
        loop.run(duration_s=1.0, lockstep=True)
        assert loop.supervisor.state.value == "RUNNING"  # the control
        stranger = profile_protocol(config, MotorBoardOptions()).encode("MotorCommand", 3, DutyCycle=0.0, Unused=0.0)
        for _ in range(20):
            backend.emulator.buses[0].send(stranger)
            loop.step()
        assert loop.supervisor.state.value == "SAFE_HOLD"
        assert "motor commands from another sender on can0 for shoulder_back_lat" in loop.supervisor.reason
        loop.run(duration_s=1.5, lockstep=True)  # the sender has gone
        loop.command("clear_fault")
        loop.command("resume")
        loop.run(duration_s=0.5, lockstep=True)
        assert loop.supervisor.state.value == "RUNNING" and backend.faults() == []
    finally:
        backend.close()


@contextmanager
def motor_boards_running(seconds: float):
    """The virtual arm on the motor-board profile after ``seconds`` of DEP in lockstep: (loop, backend,
    the profile's protocol, to put frames of others on the bus)."""
    from drivers.motorboard import profile_protocol

    config = load_config(SIM)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    try:
        loop.run(duration_s=seconds, lockstep=True)
        yield loop, backend, profile_protocol(config, MotorBoardOptions())
    finally:
        backend.close()


def test_another_sender_is_logged_once_and_every_motor_it_commands_is_named(caplog):
    with motor_boards_running(1.5) as (loop, backend, protocol):
        with caplog.at_level(logging.WARNING, logger="drivers.motorboard"):
            for i in range(20):  # motors 3 and 4 in turn, for 20 cycles
                backend.emulator.buses[0].send(protocol.encode("MotorCommand", 3 + i % 2, DutyCycle=0.0, Unused=0.0))
                loop.step()
        lines = [r.getMessage() for r in caplog.records if r.name == "drivers.motorboard"]
        assert len(lines) == 1, lines
        assert any("on can0 for shoulder_back, shoulder_back_lat" in f for f in backend.faults()), backend.faults()


@pytest.mark.parametrize("kind, latched", [("MotorStatus", True), ("MotorAux", True), ("MotorCommand", False)])
def test_a_short_frame_latches_the_motor_whose_status_it_was_and_nothing_else(kind, latched):
    """A status or aux frame cut short (DLC 4): its motor is latched, the reason says why. A motor command
    cut short comes from another sender: that is the foreign-sender fault, not this motor's status."""
    with motor_boards_running(1.0) as (loop, backend, protocol):
        signals = {"MotorCommand": {"DutyCycle": 0.0, "Unused": 0.0}, "MotorStatus": {"Omega": 0, "Position": 0},
                   "MotorAux": {"Current": 0, "Spring": 0, "Unused1": 0, "Unused2": 0}}[kind]
        frame = protocol.encode(kind, 5, **signals)
        backend.emulator.buses[0].send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data[:4],
                                                   is_extended_id=False))
        loop.step()
        reason = backend.latches.reasons[5]
        if latched:
            assert reason == f"sent a status frame myod rejects (wrong_length: {kind}_M5 has 4 bytes, expected 8)"
        else:
            assert reason is None and not backend.latches.latched.any()


def test_a_receiver_that_only_fails_is_a_lost_link_after_200_tries():
    """The transport's own rule (myod guard, jog and scan rely on it too): 199 failing receives are counted,
    the 200th in a row is a lost link; one that answers in between starts the count over."""
    import can

    from drivers.transport import RECV_ERRORS_LOST, CanTransport

    class Failing:
        answer = False

        def recv(self, timeout=None):
            if self.answer:
                return None
            raise can.CanOperationError("Failed to receive")

        def shutdown(self):
            pass

    bus = Failing()
    transport = CanTransport(bus, channel_name="can1")
    for _ in range(RECV_ERRORS_LOST - 1):
        list(transport.receive())
    assert transport.lost is None and transport.counters["recv_errors"] == RECV_ERRORS_LOST - 1
    bus.answer = True
    list(transport.receive())
    bus.answer = False
    for _ in range(RECV_ERRORS_LOST - 1):
        list(transport.receive())
    assert transport.lost is None
    list(transport.receive())
    assert transport.lost is not None and "on can1" in transport.lost


def latches(**options) -> MotorLatches:
    return MotorLatches(["a", "b"], MotorBoardOptions(**options), m_per_count=1e-6, period_s=0.01,
                        stale_after_cycles=3)


def test_current_rules_stall_at_moderate_duty_and_over_current():
    """Known answers: a motor drawing 2 A at duty 100 without moving stalls after stall_s; the same
    while moving does not; 3.6 A for over_current_s latches even while moving, 3.4 A never."""
    still, moving = np.zeros(2), np.zeros(2)
    rules = latches()
    seen = np.zeros((2, 2))
    for cycle in range(1, 40):
        seen[:] = cycle
        moving[1] += 1000  # motor b turns 1 mm per cycle
        rules.check_readings(cycle, seen, moving + still, np.zeros(2), np.zeros(2), (-2, 2))
        rules.check_drive(np.array([100.0, 100.0]), np.array([2000.0, 2000.0]))
    assert rules.latched.tolist() == [True, False] and "does not move when driven" in rules.reasons[0]
    rules = latches()
    counts = np.zeros(2)
    for cycle in range(1, 40):
        seen[:] = cycle
        counts += 1000
        rules.check_readings(cycle, seen, counts, np.zeros(2), np.zeros(2), (-2, 2))
        rules.check_drive(np.array([3000.0, 3000.0]), np.array([3600.0, 3400.0]))
    assert rules.latched.tolist() == [True, False] and "over-current" in rules.reasons[0]


def test_after_clear_fault_the_current_rules_start_over_and_latch_again_on_time():
    """The operator clears while the fault persists: a stalled motor (a) is latched again after exactly
    stall_s of driving, an over-current one (b) after exactly over_current_s: neither at once (what the
    rules had counted is forgotten), neither never."""
    rules = latches()
    stall_cycles, over_cycles = round(rules.options.stall_s / 0.01), round(rules.options.over_current_s / 0.01)
    seen, counts = np.zeros((2, 2)), np.zeros(2)

    def drive(cycles: range) -> list[int]:
        """The cycle of each motor's latch (or -1)."""
        at = [-1, -1]
        for cycle in cycles:
            seen[:] = cycle
            counts[1] += 1000  # b turns, 1 mm a cycle
            rules.check_readings(cycle, seen, counts.copy(), np.zeros(2), np.zeros(2), (-2, 2))
            rules.check_drive(np.array([3000.0, 3000.0]), np.array([0.0, 3600.0]))
            at = [c if c >= 0 else (cycle if rules.latched[k] else -1) for k, c in enumerate(at)]
        return at

    first = drive(range(1, 100))
    assert first == [stall_cycles, over_cycles]
    rules.clear()
    assert not rules.latched.any()
    again = drive(range(100, 200))
    assert again == [100 + stall_cycles - 1, 100 + over_cycles - 1], (first, again)


@pytest.mark.parametrize("reframed", [True, False])
def test_an_encoder_seen_through_flipped_signs_is_no_jump_only_after_reframe(reframed):
    """check-wiring rewires a motor whose encoder sign it measured: the same position, seen through the
    new sign, moves from +60 mm to -60 mm between two frames. After ``reframe`` (what ``rewire`` does) that
    is no encoder jump; without it (the control) the jump rule latches the motor."""
    rules = latches()
    seen = np.ones((2, 2))
    rules.check_readings(1, seen, np.array([60_000.0, 0.0]), np.zeros(2), np.zeros(2), (-2, 2))
    if reframed:
        rules.reframe()
    rules.check_readings(2, seen + 1, np.array([-60_000.0, 0.0]), np.zeros(2), np.zeros(2), (-2, 2))
    assert rules.latched.tolist() == [not reframed, False]


def test_implausible_readings_latch_at_once():
    rules = latches()
    seen = np.ones((2, 2))
    rules.check_readings(1, seen, np.zeros(2), np.zeros(2), np.zeros(2), (-2, 2))
    seen[:] = 2
    # Judged over at least 100 ms (frames come in bursts): b's 90 mm is 0.9 m/s, within twice 0.5 m/s;
    # a's 200 mm is 2 m/s, more than any motor can turn
    rules.check_readings(2, seen, np.array([200_000.0, 90_000.0]), np.zeros(2), np.zeros(2), (-2, 2))
    assert rules.latched.tolist() == [True, False] and "encoder jump" in rules.reasons[0]
    rules.clear()
    rules.check_readings(3, seen + 1, np.array([200_000.0, 90_000.0]), np.array([0.0, np.nan]),
                         np.array([0.0, 3.0]), (-2, 2))
    assert rules.latched.tolist() == [False, True] and "omega nan" in rules.reasons[1]
    rules.clear()
    rules.check_readings(10, seen + 1, np.array([200_000.0, 90_000.0]), np.zeros(2), np.zeros(2), (-2, 2))
    assert rules.latched.all() and all("sends no status for 7 cycles" in r for r in rules.reasons)


def test_omega_beyond_twice_the_fastest_tendon_latches_and_just_below_does_not():
    """Known answer: 1 count = 1 um, max_tendon_speed_m_s 0.5: omega 1010 counts/ms is 1.01 m/s of tendon,
    beyond twice 0.5; -999.5 (0.9995 m/s) is within."""
    rules = latches()
    seen = np.ones((2, 2))
    rules.check_readings(1, seen, np.zeros(2), np.array([1010.0, -999.5]), np.zeros(2), (-2, 2))
    assert rules.latched.tolist() == [True, False] and "1.01 m/s of tendon" in rules.reasons[0]


def test_a_motor_is_latched_for_running_against_its_duty_only_beyond_stall_motion():
    """Known answers, 1 count = 1 um, stall_motion_m 0.2 mm: pushed up (duty +500) while its encoder runs
    down 0.05 mm a cycle at a steady omega, a is latched once it has gone more than 0.2 mm the wrong way
    (the fifth cycle of motion); b, doing the same while slowing down (coasting on), never is."""
    rules = latches()
    seen, counts = np.zeros((2, 2)), np.zeros(2)
    latched_at = [None, None]
    for cycle in range(1, 12):
        seen[:] = cycle
        counts -= 50.0  # both run down 50 um a cycle
        omega = np.array([-5.0, -5.0 * 0.8 ** cycle])  # a steady; b slowing by a fifth a cycle
        rules.check_readings(cycle, seen, counts.copy(), omega, np.zeros(2), (-2, 2))
        rules.check_drive(np.array([500.0, 500.0]), np.zeros(2))
        latched_at = [c if c is not None else (cycle if rules.latched[k] else None) for k, c in enumerate(latched_at)]
    # The first cycle's motion answers no push yet (nothing was sent before it), the push's first 20 ms
    # (two cycles) are not judged; then 4 x 50 um = 0.2 mm is not beyond, the fifth is.
    assert latched_at == [8, None], latched_at
    assert "moves against its duty (0.2 mm" in rules.reasons[0]


# -- the same over TCP: myod sim (the boards, faults injected) and myod run as two processes -------------
def tcp_config(tmp_path, port: int) -> str:
    data = yaml.safe_load(TCP.read_text())
    data["backend"]["options"]["bus_kwargs"]["port"] = port
    path = tmp_path / "motor-tcp.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.realtime
def test_every_fault_over_tcp_at_once_each_on_its_own_motor(tmp_path):
    """The five faults at once, each on a motor of its own, injected into myod sim's boards while myod run
    drives them over TCP (two real-time processes; a loaded machine may trip other things too). For each
    faulty motor its spring stays within full scale. A bad reading (silent, jump, infinite omega): from
    0.5 s after the fault on its board holds duty 0 (at most 1 % of full scale) and the daemon names it.
    A motor that does not move (stalled, frozen encoder): never driven at stall_duty or more for longer
    than stall_s and a little; below that duty the host cannot tell it from a motor held still by
    friction (docs/safety.md), so it is stopped as soon as it is driven harder and may sit at a low duty
    until then. Every other motor is never latched."""
    faulty = dict(zip(InjectedFault.KINDS, ["shoulder_lat", "shoulder_back", "shoulder_med", "biceps", "triceps"]))
    port = free_port()
    sim = subprocess.Popen(MYOD + ["sim", "--config", str(SIM), "--listen", f"127.0.0.1:{port}"] + [
        arg for kind, muscle in faulty.items() for arg in ("--fault", f"{muscle}:{kind}@{FAULT_AT_S:g}+{FAULT_FOR_S:g}")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        daemon = subprocess.run(MYOD + ["run", "--config", tcp_config(tmp_path, port), "--no-zenoh",
                                        "--duration", f"{FAULT_AT_S + FAULT_FOR_S + 0.5:g}"],
                                capture_output=True, text=True, timeout=120)
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=30)
    finally:
        sim.kill()
    reports = yaml.safe_load(summary_of(out)["faults"])
    latched = yaml.safe_load(summary_of(daemon.stdout)["backend"])["latched_motors"]
    for kind, muscle in faulty.items():
        report = reports[f"{muscle}:{kind}"]
        assert 0.0 <= report["spring_mm"][0] and report["spring_mm"][1] <= FULL_SCALE_MM, (kind, report)
        if kind in ("stalled", "encoder_frozen"):
            assert report["driven_hard_s"] <= 0.2 + 0.15, (kind, report, daemon.stderr[-3000:])
        else:
            assert report["driven_until_s"] <= 0.5 and report["max_duty_after_0_5_s"] <= 0.01 * DUTY_MAX, \
                (kind, report, daemon.stderr[-3000:])
            assert muscle in latched and f"motor of {muscle}" in daemon.stderr, (kind, latched)
    # No healthy motor latched, unless a loaded machine stalled the simulator's process for longer than
    # stale_after_cycles: then every motor is rightly latched as silent, and for nothing else.
    assert all(muscle in faulty.values() or reason.startswith("sends no status")
               for muscle, reason in latched.items()), latched
    assert int(summary_of(out)["dislocations"]) == 0


def two_bus_loop():
    from myod.config import parse_config
    from myod.yaml_safe import load_yaml

    data = load_yaml(SIM.read_text())
    data["backend"]["options"]["extra_buses"] = [["biceps", "triceps", "biarticular"]]
    config = parse_config(data)
    backend = create_backend(config)
    return ControlLoop(config, backend), backend


@pytest.mark.parametrize("bus", [0, 1])
@pytest.mark.parametrize("how", ["silent", "errors"])
def test_a_link_dead_on_the_receive_side_of_either_bus_is_a_fault(bus, how):
    """The adapter's receive side dies (a socketcand peer gone: recv answers nothing for ever; or every
    recv raises) while sending still seems to work: on either bus the run ends in FAULT, naming the bus.
    The control: the same two buses, healthy, run on."""
    import can

    loop, backend = two_bus_loop()
    try:
        loop.run(duration_s=2.0, lockstep=True)
        assert loop.link_lost is None and loop.supervisor.state.value == "RUNNING"  # the control
        transport = backend.transports[bus]

        def dead(timeout=None):
            if how == "errors":
                raise can.CanOperationError("Failed to receive: connection reset")
            return None

        transport.bus.recv = dead
        loop.run(duration_s=5.0, lockstep=True)
        assert loop.link_lost is not None and f"on can{bus})" in loop.link_lost
        assert loop.supervisor.state.value == "FAULT" and "robot link lost (receive" in loop.supervisor.reason
    finally:
        backend.close()


@pytest.mark.parametrize("pause_s, enabled, fault", [(0.5, True, True), (0.05, True, False), (0.5, False, False)],
                         ids=["frozen", "hiccup", "frozen-safety-off"])
def test_a_frozen_loop_is_a_fault_and_every_motor_is_held(pause_s, enabled, fault):
    """A real-time loop (on a virtual clock: exact, whatever the machine's load) whose cycle 101 starts
    0.5 s after cycle 100 (the process was stopped, the VM stalled): FAULT, duty 0 to every motor from
    then on, until clear_fault. The controls: a 50 ms hiccup, and the same freeze with the safety off."""
    config = load_config(SIM)
    config.safety.enabled = enabled
    backend = create_backend(config)
    clock = VirtualClock()
    loop = ControlLoop(config, backend, clock=clock, sleep=clock.sleep)
    duties = []

    def on_cycle(cycle) -> None:
        if cycle.index == 100:
            clock.now += pause_s
        if cycle.index > 100:
            duties.append(backend.duty.copy())

    try:
        loop.run(duration_s=1.5, on_cycle=on_cycle)
        assert loop.stats.overruns == 1  # the late cycle, counted either way
        if fault:
            assert loop.supervisor.state.value == "FAULT"
            assert loop.supervisor.reason.startswith("the loop was frozen for 510 ms")  # the pause and its cycle
            entered = next(e for e in reversed(loop.events.recent) if e.kind == "state")
            assert entered.time == pytest.approx(1.0)  # robot time: cycle 101, the first after the pause
            assert not np.any(duties[1:]) and np.all(backend.emulator.duty == 0.0)
            loop.command("clear_fault")
            loop.command("resume")
            clock.now += 5.0  # between two runs: the caller's pause, not a freeze
            loop.run(duration_s=0.5)
            assert loop.supervisor.state.value == "RUNNING"
            assert np.any(backend.duty != 0.0)  # driven again, once an operator cleared it
        else:
            assert loop.supervisor.state.value == "RUNNING"
            assert not any("frozen" in e.message for e in loop.events.recent) and np.any(duties[-1])
    finally:
        backend.close()


@pytest.mark.realtime
def test_myod_sim_refuses_a_fault_it_cannot_inject(tmp_path):
    bad = [(["--fault", "biceps:stalled@1+1"], "only the motor-board profile's boards"),  # myod's protocol
           (["--config", str(SIM), "--fault", "bicep:stalled@1+1"], "no such muscle 'bicep'"),
           (["--config", str(SIM), "--fault", "biceps:melted@1+1"], "kind 'melted' is not one of"),
           (["--config", str(SIM), "--fault", "biceps:stalled"], "expected MUSCLE:KIND@START+DURATION")]
    for args, message in bad:
        proc = subprocess.run(MYOD + ["sim", "--listen", "127.0.0.1:0", "--duration", "0.1"] + args,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and message in proc.stderr, (args, proc.stderr)


def _latch_and_duty(kind: str, idle: bool, seconds: float = FAULT_AT_S + 3.0) -> tuple[int | None, list[float]]:
    """Cycle by cycle on the virtual arm, the biceps faulty from FAULT_AT_S: (the cycle its motor was latched,
    the duty sent to it every cycle). ``idle``: between cycles the wait a real-time run has, in which the
    frames are taken in (``MotorBoardBackend.idle``), on a virtual clock."""
    config = load_config(SIM)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    k, clock = config.muscle_names.index("biceps"), VirtualClock(0.0)
    backend.emulator.injected.append(InjectedFault(k, kind, FAULT_AT_S, FAULT_FOR_S))
    latched_at, duties = None, []
    try:
        for cycle in range(round(seconds / loop.period_s)):
            loop.step()
            if latched_at is None and backend.latches.latched[k]:
                latched_at = cycle
            duties.append(float(backend.duty[k]))
            if idle:
                backend.idle(clock.now + loop.period_s, clock, clock.sleep)
    finally:
        backend.close()
    return latched_at, duties


@pytest.mark.parametrize("kind", InjectedFault.KINDS)
def test_with_frames_taken_in_between_cycles_a_bad_motor_gets_duty_0_in_the_cycle_it_is_latched_and_keeps_it(kind):
    """Real time takes the boards' frames in while it waits between cycles: each kind of bad data latches the
    motor on the very cycle it does without that wait (the lockstep counterfactual), the duty sent to it
    that cycle is already 0, and it stays 0 for the rest of the run, through the trip to SAFE_HOLD."""
    plain_at, _ = _latch_and_duty(kind, idle=False)
    latched_at, duties = _latch_and_duty(kind, idle=True)
    assert latched_at is not None and latched_at == plain_at
    assert any(d != 0.0 for d in duties[:latched_at])  # it was being driven before
    assert all(d == 0.0 for d in duties[latched_at:])
