"""The CAN path: the DBC, the driver against the emulated boards, and every fault the emulator injects."""

from __future__ import annotations

import can
import numpy as np
import pytest

from conftest import make_config
from drivers import protocol as proto
from drivers.protocol import FrameError, Protocol
from myod.backend import Command
from myod.registry import create_backend
from myod.config import ConfigError
from myod.control.loop import ControlLoop


# -- the protocol ------------------------------------------------------------------------------------
def test_function_codes_put_safety_first():
    p = Protocol()
    ids = {m.name: m.frame_id for m in p.db.messages}
    assert ids["EStop"] == 0 and min(ids.values()) == 0  # wins every arbitration
    assert max(v for k, v in ids.items() if k.startswith("Fault")) < ids["Sync"]
    assert ids["Sync"] < min(v for k, v in ids.items() if k.startswith("Setpoints"))
    assert max(v for k, v in ids.items() if k.startswith("Setpoints")) < ids["Status_M0"]
    assert all(v <= 0x7FF for v in ids.values())  # classic 11-bit identifiers
    assert p.n_boards == 3 and p.n_muscles == 12


def test_round_trip_and_rejections():
    p = Protocol()
    msg = p.encode("Status", 5, Position=-3.21, Spring=12.5, Velocity=-40, Sequence=9, SyncEcho=3, Faults=0)
    frame = p.decode(msg)
    assert (frame.kind, frame.node) == ("Status", 5)
    assert frame.signals["Position"] == pytest.approx(-3.21) and frame.signals["Spring"] == pytest.approx(12.5)
    cases = [
        (can.Message(arbitration_id=0x7F3, data=b"", is_extended_id=False), "unknown_id"),
        (can.Message(arbitration_id=0x285, data=bytes(msg.data[:6]), is_extended_id=False), "wrong_length"),
        (can.Message(arbitration_id=0x285, data=bytes(8), is_extended_id=True), "unknown_id"),
    ]
    junk = bytearray(msg.data)
    junk[2:5] = b"\x00\x00\xf8"  # spring displacement far below zero
    cases.append((can.Message(arbitration_id=0x285, data=junk, is_extended_id=False), "out_of_range"))
    for bad, reason in cases:
        with pytest.raises(FrameError) as info:
            p.decode(bad)
        assert info.value.reason == reason
    with pytest.raises(Exception):
        p.encode("Setpoints", 0, Mode=1, Setpoint0=500.0, Setpoint1=0, Setpoint2=0, Setpoint3=0)


# -- the driver against the emulated boards ----------------------------------------------------------
@pytest.fixture
def rig(default_data):
    """The default config: the CAN driver and the emulated boards on a virtual bus, plus its loop."""
    config = make_config(default_data)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    yield loop, backend, backend.emulator
    backend.close()


def run(loop, seconds):
    loop.run(duration_s=seconds, lockstep=True)
    return loop.backend.health()


def test_bring_up_configures_every_board_and_arms_them_right_before_the_first_cycle(rig):
    """Armed boards time out if the host's frames stop: so bring-up configures them, and the loop arms
    them only at its first cycle, when everything else is built (a slow start never latches them)."""
    loop, backend, emulator = rig
    assert not any(b.state == proto.ARMED for b in emulator.boards)
    assert "ARMED" not in {b["state"] for b in backend.health()["boards"].values()}
    loop.step()
    assert {b["state"] for b in backend.health()["boards"].values()} == {"ARMED"}
    assert all(b.state == proto.ARMED and b.configured for b in emulator.boards)
    health = run(loop, 2.0)
    assert health["counters"] == {} and loop.stats.invalid_cycles == 0


def test_lockstep_through_can_is_deterministic(default_data):
    def trajectory(data):
        config = make_config(data)
        backend = create_backend(config)
        xs = []
        ControlLoop(config, backend).run(duration_s=3.0, lockstep=True,
                                         on_cycle=lambda c: xs.append(c.measurement.x.copy()))
        backend.close()
        return np.array(xs)

    a, b = trajectory(default_data), trajectory(default_data)
    assert a.tobytes() == b.tobytes()
    default_data["seed"] = 5
    assert not np.array_equal(a, trajectory(default_data))


def test_the_arm_moves_through_the_can_path(rig):
    loop, backend, _ = rig
    tips = []
    loop.run(duration_s=20.0, lockstep=True,
             on_cycle=lambda c: tips.append(backend.ground_truth()["tip_position_m"]) if c.index % 10 == 0 else None)
    assert np.linalg.norm(np.std(np.array(tips)[100:], axis=0)) > 0.02
    # ... under the controller all along: every reading plausible, even where the reflex takes a motor
    # beyond l = -1 (safety.reflex_reach), and no trip.
    assert loop.stats.invalid_cycles == 0 and loop.supervisor.state.value == "RUNNING"


def test_dropped_frames_are_counted_as_sequence_gaps(rig):
    loop, backend, emulator = rig
    emulator.faults.drop_probability = 0.2
    health = run(loop, 3.0)
    assert health["counters"]["sequence_gap"] > 300  # ~20 % of 3300 status frames
    assert type(health["counters"]["sequence_gap"]) is int  # printed as a number, not np.int64(...)
    assert loop.stats.steps == 300  # and the loop went on


def test_delayed_frames_are_stale_and_never_used(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.faults.delay_periods = 6
    cycles = []
    loop.run(duration_s=1.0, lockstep=True, on_cycle=cycles.append)
    assert backend.health()["counters"]["stale_cycles"] >= 90
    assert all(c.y is None for c in cycles[10:])  # old samples never reach the controller
    assert not cycles[-1].measurement.valid.any()
    assert loop.supervisor.state.value in ("SAFE_HOLD", "FAULT") and "no valid sensor data" in loop.supervisor.reason
    emulator.faults.delay_periods = 0
    run(loop, 0.5)
    assert loop.step().y is None  # fresh again, but holding until the operator says otherwise
    loop.command("clear_fault")
    loop.command("resume")
    assert loop.step().y is not None


def test_corrupt_frames_are_rejected_counted_and_never_acted_on(rig):
    loop, backend, emulator = rig
    emulator.faults.corrupt_probability = 0.3
    alpha = loop.config.sensors.alpha
    springs = []
    loop.run(duration_s=3.0, lockstep=True, on_cycle=lambda c: springs.append(c.measurement.s))
    counters = backend.health()["counters"]
    assert counters["unknown_id"] > 0 and counters["wrong_length"] > 0 and counters["out_of_range"] > 0
    springs = np.array(springs)
    assert np.all(np.isfinite(springs)) and springs.min() >= -alpha  # no garbage got through


def test_a_silent_board_makes_its_muscles_stale(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.faults.silent_boards = {1}
    cycle = None
    for _ in range(10):
        cycle = loop.step()
    on_board_1 = np.array([proto.board_of(m.id) == 1 for m in loop.config.muscles])
    assert not cycle.measurement.valid[on_board_1].any() and cycle.measurement.valid[~on_board_1].all()
    assert cycle.y is None and backend.health()["counters"]["stale_cycles"] >= 5
    emulator.faults.silent_boards = set()
    for _ in range(3):
        cycle = loop.step()
    assert cycle.measurement.valid.all() and cycle.y is not None


def test_a_rebooted_board_is_reconfigured_and_waits_for_the_operator(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.reboot(2)
    run(loop, 1.0)
    board = backend.health()["boards"][2]
    assert board["reboots"] == 1 and board["waiting_for_rearm"] and board["state"] != "ARMED"
    assert emulator.boards[2].configured and emulator.boards[2].state == proto.READY  # config re-sent
    assert not loop.step().measurement.valid[[m.id >= 8 for m in loop.config.muscles]].any()
    backend.arm(2)  # the operator
    run(loop, 0.2)
    assert backend.health()["boards"][2]["state"] == "ARMED" and loop.step().measurement.valid.all()
    emulator.reboot(2)  # and again: every reboot is counted
    run(loop, 0.5)
    assert backend.health()["boards"][2]["reboots"] == 2


def hold_check(emulator, backend):
    """Held in a posture near pretension: no tendon below a third of pretension, the mean close to it."""
    spring = emulator.arm.spring_deflection()
    pretension = backend.calibration.alpha * backend.calibration.spring_max_m
    assert np.all(spring >= pretension / 3 - 0.001), spring
    assert abs(spring.mean() - pretension.mean()) < 0.004, spring


def test_host_silence_makes_boards_hold_at_pretension_and_latch(rig):
    loop, backend, emulator = rig
    run(loop, 2.0)
    for _ in range(100):  # the host stops talking; physics goes on
        emulator.advance(0.01)
    assert all(b.state == proto.HOLD and b.latched & proto.LATCHED_HOST_TIMEOUT for b in emulator.boards)
    hold_check(emulator, backend)
    backend.read()
    # What the summary and the trip reason say, board by board.
    assert backend.faults() == [f"board {i} HOLD (latched HOST_TIMEOUT)" for i in range(3)]
    assert backend.health()["counters"]["board_fault_1"] == 3
    backend.arm()  # not enough: the fault is latched
    emulator.advance(0.01)
    backend.read()
    assert all(b.state == proto.HOLD for b in emulator.boards)
    assert backend.health()["counters"]["commands_rejected"] == 3
    backend.clear_faults()
    backend.arm()
    run(loop, 0.2)
    assert all(b.state == proto.ARMED for b in emulator.boards)


def test_estop_holds_at_pretension(rig):
    loop, backend, emulator = rig
    run(loop, 2.0)
    backend.estop()
    run(loop, 1.0)  # the loop keeps sending set points: the boards ignore them
    assert all(b.state == proto.HOLD and b.latched & proto.LATCHED_ESTOP for b in emulator.boards)
    hold_check(emulator, backend)


def test_send_errors_do_not_stop_the_loop(rig):
    loop, backend, _ = rig
    loop.step()  # the boards armed (Backend.begin); from here on every third frame is lost
    real_send, calls = backend.bus.send, [0]

    def flaky(msg, timeout=None):
        calls[0] += 1
        if calls[0] % 3 == 0:
            raise can.CanOperationError("Transmit buffer full [Error Code 105]")
        real_send(msg, timeout)

    backend.bus.send = flaky
    run(loop, 1.0)
    assert backend.health()["counters"]["send_errors"] > 50 and loop.stats.steps == 101


def test_bus_off_and_strangers_are_reported(rig):
    loop, backend, emulator = rig
    emulator.bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))  # CAN_ERR_BUSOFF
    emulator.bus.send(can.Message(arbitration_id=0x7E5, data=b"\x01", is_extended_id=False))
    health = run(loop, 0.1)
    assert health["bus_off"] and health["counters"]["error_frames"] == 1 and health["counters"]["unknown_id"] == 1


def test_can_backend_needs_calibration_and_reachable_boards(default_data, tmp_path, capsys):
    default_data["backend"] = {"name": "can", "options": {"interface": "virtual", "channel": "nobody-here",
                                                          "bringup_timeout_s": 0.3}}
    with pytest.raises(ConfigError, match=r"muscles\[0\]\.calibration: required for the CAN backend"):
        make_config(default_data)
    for muscle in default_data["muscles"]:
        muscle["calibration"] = {"length_min_m": -0.012, "length_max_m": 0.012, "spring_max_m": 0.05}
    config = make_config(default_data)
    with pytest.raises(ConnectionError, match=r"no heartbeat from board\(s\) \[0, 1, 2\]"):
        create_backend(config)
    default_data["muscles"][0]["calibration"]["length_max_m"] = 0.5
    with pytest.raises(ConfigError, match=r"muscles\[0\]\.calibration: muscle 'shoulder_front' may be set .* "
                                          r"to 0\.5 m; the protocol carries set points within \[-0\.16384"):
        make_config(default_data)
    # Inside the range itself, but the reflex's reach below l = -1 (a half range of 90 mm) is not.
    default_data["muscles"][0]["calibration"].update(length_min_m=-0.09, length_max_m=0.09)
    with pytest.raises(ConfigError, match=r"muscles\[0\]\.calibration: .* from -0\.18 m .*reflex_reach 1 "):
        make_config(default_data)
    default_data["safety"] = {"reflex_reach": 0.5}
    make_config(default_data)


def test_the_virtual_boards_refuse_a_calibration_the_protocol_cannot_carry_before_the_run(default_data):
    """The virtual arm's own calibration is not in the config: the driver checks the one it is given,
    instead of failing to encode a set point mid-run."""
    default_data["backend"] = {"name": "sim-can", "options": {"motor_half_range_m": 0.09}}
    with pytest.raises(ConfigError, match=r"muscles\[0\]\.calibration: .*reflex_reach 1 half ranges"):
        create_backend(make_config(default_data))


def test_an_error_frame_that_is_not_bus_off_is_counted_and_the_bus_stays_on(rig):
    loop, backend, emulator = rig
    emulator.bus.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))  # CAN_ERR_CRTL
    emulator.bus.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))
    health = run(loop, 0.1)
    assert not health["bus_off"] and health["counters"]["error_frames"] == 2


def test_a_non_finite_set_point_puts_its_board_in_hold_and_each_is_counted(rig):
    """Never a NaN on the bus: the board with one holds at pretension (mode HOLD); the others go on."""
    loop, backend, _ = rig
    run(loop, 0.2)
    sent = []
    real_send = backend.bus.send
    backend.bus.send = lambda msg, timeout=None: (sent.append(msg), real_send(msg, timeout))[1]
    names = loop.config.muscle_names
    setpoint = np.zeros(11)
    setpoint[names.index("shoulder_front")] = np.nan  # board 0
    setpoint[names.index("triceps")] = np.nan  # board 2 (an infinity is clamped to the range: finite)
    for _ in range(3):
        backend.write(Command(setpoint.copy()))
    modes = {}
    for msg in sent:
        frame = backend.protocol.decode(msg)
        if frame.kind == "Setpoints":
            modes.setdefault(frame.node, set()).add(int(frame.signals["Mode"]))
    assert modes == {0: {proto.MODE_HOLD}, 1: {proto.MODE_POSITION}, 2: {proto.MODE_HOLD}}
    assert backend.health()["counters"]["nonfinite_setpoints"] == 6


def test_set_points_reach_the_boards_to_a_hundredth_of_a_millimetre(rig):
    """The DBC's set-point resolution is 0.01 mm: the driver must not round coarser."""
    loop, backend, emulator = rig
    run(loop, 0.2)
    setpoint = np.linspace(-0.9, 0.9, 11)
    backend.write(Command(setpoint))
    emulator.advance(0.01)
    expected = backend.calibration.setpoint_m(setpoint)
    for k, muscle in enumerate(loop.config.muscles):
        board, slot = divmod(muscle.id, proto.SLOTS_PER_BOARD)
        assert emulator.boards[board].setpoint_m[slot] == pytest.approx(expected[k], abs=5.1e-6)


def test_set_points_never_leave_the_calibrated_range(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    backend.write(Command(np.full(11, 9.0)))
    emulator.advance(0.01)
    half_range = {m.id: h for m, h in zip(loop.config.muscles, backend.calibration.half_range_m)}
    for board in emulator.boards:
        for slot, setpoint in enumerate(board.setpoint_m):
            limit = half_range.get(proto.SLOTS_PER_BOARD * board.index + slot, 0.0)
            assert abs(setpoint) <= limit + 1e-5


def test_only_errors_of_a_gone_link_count_as_link_loss():
    import errno

    from drivers.transport import link_failure

    wrapped = can.CanOperationError("Failed to receive")
    wrapped.__cause__ = ConnectionResetError(errno.ECONNRESET, "Connection reset by peer")
    assert link_failure(BrokenPipeError(errno.EPIPE, "Broken pipe")) and link_failure(wrapped)
    assert link_failure(OSError(errno.ENODEV, "No such device"))
    full = can.CanOperationError("Transmit buffer full")
    full.__cause__ = OSError(errno.ENOBUFS, "No buffer space available")
    assert not link_failure(full) and not link_failure(OSError(errno.ENETDOWN, "Network is down"))


# -- what the driver must not believe ------------------------------------------------------------------
def position_mm(backend, k, where):
    """The Status Position (mm) of muscle k at normalised length ``where``."""
    c = backend.calibration
    return round((c.centre_m[k] + where * c.half_range_m[k]) * 1000.0, 3)


@pytest.mark.parametrize("beyond", [1.0, -1.0])
def test_an_implausible_motor_position_makes_its_muscle_invalid(rig, beyond):
    loop, backend, emulator = rig
    run(loop, 0.5)
    margin = backend.options.max_length_excursion - 1.0
    end = 1.0 if beyond > 0 else -1.0 - backend.calibration.reach  # the set-point envelope
    # The control: a wrong position just inside the margin cannot be told from a real one.
    emulator.faults.status_override = {0: {"Position": position_mm(backend, 0, end + beyond * 0.8 * margin)}}
    cycles = [loop.step() for _ in range(3)]
    assert cycles[-1].measurement.valid.all() and cycles[-1].y is not None
    emulator.faults.status_override = {0: {"Position": position_mm(backend, 0, end + beyond * 1.2 * margin)}}
    cycles = [loop.step() for _ in range(3)]
    assert not cycles[-1].measurement.valid[0] and cycles[-1].measurement.valid[1:].all()
    assert cycles[-1].y is None  # never handed to the controller
    run(loop, 0.2)
    assert loop.supervisor.state.value == "SAFE_HOLD" and "shoulder_front" in loop.supervisor.reason


def test_status_frames_of_a_muscle_the_config_lacks_are_counted_and_ignored(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    assert 11 not in [m.id for m in loop.config.muscles]
    emulator.faults.status_override = {11: {"Position": 100.0, "Spring": 300.0}}
    before = backend.health()["counters"].get("unknown_muscle", 0)
    cycles = []
    loop.run(duration_s=0.5, lockstep=True, on_cycle=cycles.append)
    # One per status period (10 ms): 50 sent, the last still on the bus when the run ends.
    assert backend.health()["counters"]["unknown_muscle"] - before == 49
    assert all(c.measurement.valid.all() and c.y is not None for c in cycles)
    assert loop.supervisor.state.value == "RUNNING"


def test_an_out_of_range_status_is_counted_and_never_used(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.faults.status_override = {0: {"Spring": -100.0}}  # a sensor that cannot read below -5 mm
    before = backend.health()["counters"].get("out_of_range", 0)
    cycles = [loop.step() for _ in range(6)]  # the first still reads what was sent before
    assert backend.health()["counters"]["out_of_range"] - before >= 4
    assert all(c.measurement.s[0] == cycles[0].measurement.s[0] for c in cycles)  # the last good reading, ...
    assert not cycles[-1].measurement.valid[0] and cycles[-1].y is None  # ... and soon stale


def test_boards_holding_on_their_own_keep_every_tendon_above_slack_when_the_arm_is_pushed(rig):
    loop, backend, emulator = rig
    run(loop, 2.0)
    for _ in range(30):  # the host stops talking: the boards hold
        emulator.advance(0.01)
    assert all(b.state == proto.HOLD for b in emulator.boards)
    pretension = backend.calibration.alpha * backend.calibration.spring_max_m
    lowest = np.full(11, np.inf)
    for push in range(3):  # someone pushes the held arm about (a jump in pose: it takes the boards a moment)
        emulator.arm.perturb_pose(0.35)
        for k in range(100):
            emulator.advance(0.01)
            if k >= 30:
                lowest = np.minimum(lowest, emulator.arm.spring_deflection())
    # Taut throughout, once the boards had a moment (0.3 s) to react; slack tendons with a hold that only
    # goes back to the hold posture.
    assert np.all(lowest > 0.1 * pretension), lowest


def test_the_reflex_may_shorten_beyond_the_calibrated_range_through_the_boards(rig):
    """Set points down to -1 - safety.reflex_reach reach the boards as such: the motors' travel beyond
    l = -1 is the reflex's room, and a driver clipping at -1 would take it away."""
    loop, backend, emulator = rig
    run(loop, 0.2)
    reach = loop.config.safety.reflex_reach
    setpoint = np.zeros(11)
    setpoint[0] = -1.0 - reach
    backend.write(Command(setpoint))
    emulator.process()
    c = backend.calibration
    expected_mm = (c.centre_m[0] - (1.0 + reach) * c.half_range_m[0]) * 1000.0
    assert emulator.boards[0].setpoint_m[0] * 1000.0 == pytest.approx(expected_mm, abs=0.01)


def test_a_board_fault_frame_is_acted_on_at_once(rig, caplog):
    """A board that latches a fault says so in a Fault frame: the driver reports the board as held from
    that frame on, not a heartbeat (up to a second) later, and logs the fault by its DBC name."""
    import logging

    loop, backend, emulator = rig
    run(loop, 0.5)
    board = emulator.boards[1]
    emulator._latch(board, proto.FAULT_HOST_TIMEOUT, proto.LATCHED_HOST_TIMEOUT)  # as its firmware would
    with caplog.at_level(logging.ERROR, logger="drivers.can_backend"):
        backend.read()
    assert backend.health()["counters"]["board_fault_1"] == 1
    assert "board 1 fault HOST_TIMEOUT (the whole board): holding at pretension until cleared (clear_fault: " \
        "the TUI's c)" in caplog.text
    assert any(fault.startswith("board 1 HOLD") for fault in backend.faults()), backend.faults()
    loop.step()
    assert loop.supervisor.state.value == "SAFE_HOLD" and "board 1" in loop.supervisor.reason


def test_the_robots_calibration_keeps_the_reflexs_room_below_the_range():
    """What the hardware driver builds from the config's per-muscle calibration (sim-tcp.yaml: the
    virtual arm's as a real arm's would be written)."""
    from drivers.can_backend import calibration_from_config
    from myod.config import load_config
    from conftest import REPO

    config = load_config(REPO / "configs" / "sim-tcp.yaml")
    calibration = calibration_from_config(config)
    reach = config.safety.reflex_reach
    m = config.muscles[0].calibration
    half = 0.5 * (m.length_max_m - m.length_min_m)
    assert calibration.setpoint_m(np.full(11, -1.0 - reach))[0] == pytest.approx(m.length_min_m - reach * half)
    assert calibration.setpoint_m(np.full(11, -9.0))[0] == pytest.approx(m.length_min_m - reach * half)


def test_sample_driven_reads_wait_a_bounded_time_and_use_only_fresh_samples(default_data):
    """``sample_driven``: read() sends the Sync and waits up to sample_wait_ms for the samples it asked
    for. In lockstep the emulated boards sample only during the physics step after it, so every read
    waits its bound, is counted late, and goes on with the previous cycle's samples (fresh by their Sync
    echo): bounded whatever the boards do, and never a stale sample."""
    config = make_config(default_data, **{"backend.options.sample_driven": True})
    backend = create_backend(config)
    try:
        loop = ControlLoop(config, backend)
        cycles = []
        loop.run(duration_s=0.5, lockstep=True, on_cycle=cycles.append)
        assert backend.health()["counters"]["late_samples"] == 50
        assert loop.stats.invalid_cycles == 0 and all(c.y is not None for c in cycles[1:])
        backend.emulator.faults.silent_boards = {2}
        loop.run(duration_s=0.1, lockstep=True, on_cycle=cycles.append)
        assert not cycles[-1].measurement.valid[8:].any() and cycles[-1].measurement.valid[:8].all()
    finally:
        backend.close()


def test_a_board_keeps_every_fault_it_latched_until_they_are_cleared(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    board = emulator.boards[0]
    loop.command("estop")
    run(loop, 0.1)
    assert board.latched == proto.LATCHED_ESTOP
    emulator._latch(board, proto.FAULT_HOST_TIMEOUT, proto.LATCHED_HOST_TIMEOUT)  # a second fault on top
    assert board.latched == proto.LATCHED_ESTOP | proto.LATCHED_HOST_TIMEOUT
    run(loop, 1.1)  # a heartbeat: the host knows both
    assert backend.health()["boards"][0]["latched"] == proto.LATCHED_ESTOP | proto.LATCHED_HOST_TIMEOUT
    loop.command("clear_fault")
    run(loop, 0.3)
    assert board.latched == 0 and backend.faults() == []


@pytest.mark.parametrize("delay, used", [(3, True), (4, False)])
def test_a_sample_is_used_up_to_stale_after_cycles_old_and_never_older(rig, delay, used):
    """stale_after_cycles = 3: samples arriving 3 periods late are still used, 4 periods late never."""
    loop, backend, emulator = rig
    assert backend.options.stale_after_cycles == 3
    run(loop, 0.5)
    emulator.faults.delay_periods = delay
    valid = [loop.step().measurement.valid.all() for _ in range(15)]
    assert all(valid) if used else (not any(valid[delay:]))


def test_a_silent_board_is_trusted_for_exactly_stale_after_cycles_more(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.faults.silent_boards = {0}
    valid = [bool(loop.step().measurement.valid[0]) for _ in range(8)]
    limit = backend.options.stale_after_cycles
    assert valid == [True] * (limit + 1) + [False] * (7 - limit)  # its last sample, then limit cycles old


def test_a_board_not_armed_does_not_make_a_silent_one_valid(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    emulator.reboot(2)  # board 2 waits for the operator: its muscles are not ours to control
    emulator.faults.silent_boards = {0}
    for _ in range(10):
        cycle = loop.step()
    on_board = np.array([proto.board_of(m.id) for m in loop.config.muscles])
    assert not cycle.measurement.valid[on_board == 0].any() and not cycle.measurement.valid[on_board == 2].any()
    assert cycle.measurement.valid[on_board == 1].all()


def test_plausibility_is_counted_from_each_muscles_own_encoder_zero(default_data):
    """Encoders that count from anywhere (up to 20 mm from the neutral posture, more than the 12 mm half
    range): readings of an arm at rest are plausible, and DEP runs."""
    config = make_config(default_data, **{"backend.options.encoder_zero_spread_m": 0.02})
    backend = create_backend(config)
    try:
        assert np.any(np.abs(backend.calibration.centre_m) > backend.calibration.half_range_m)
        loop = ControlLoop(config, backend)
        cycles = []
        loop.run(duration_s=1.0, lockstep=True, on_cycle=cycles.append)
        assert all(c.measurement.valid.all() for c in cycles) and loop.supervisor.state.value == "RUNNING"
    finally:
        backend.close()


def test_a_board_repeating_one_sample_makes_its_muscle_stale_and_every_repeat_is_counted(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    before = backend.health()["counters"]
    emulator.faults.status_override = {0: {"Sequence": 7}}  # the same sample number again and again
    valid = [bool(loop.step().measurement.valid[0]) for _ in range(20)]
    counters = backend.health()["counters"]
    # The first cycle reads what was sent before; the second the first 7 (a jump, counted as a gap); the
    # other 18 are repeats, never fresh: the muscle is trusted for stale_after_cycles more, then not.
    assert counters["sequence_repeat"] - before.get("sequence_repeat", 0) == 18
    assert counters.get("sequence_gap", 0) - before.get("sequence_gap", 0) > 0
    limit = backend.options.stale_after_cycles
    assert valid == [True] * (limit + 2) + [False] * (18 - limit)
    assert counters["stale_cycles"] - before.get("stale_cycles", 0) == 18 - limit


@pytest.mark.parametrize("sample_driven", [False, True])
def test_every_board_is_configured_as_the_config_says(default_data, sample_driven):
    """What the boards hold when the host goes quiet is what the host told them at bring-up: the host
    timeout, the status period (0: sample on every Sync), each tendon's pretension and hold position (the
    calibration centre, l = 0), and no tendon (hold where it is) on an unused slot."""
    config = make_config(default_data, **{"backend.options.host_timeout_ms": 120,
                                          "backend.options.encoder_zero_spread_m": 0.01,  # centres not at 0
                                          "backend.options.sample_driven": sample_driven})
    backend = create_backend(config)
    try:
        backend.begin()  # bring-up complete: configured, then armed
        c = backend.calibration
        for board in backend.emulator.boards:
            assert board.timeout_s == pytest.approx(0.120) and board.sample_on_sync is sample_driven
            assert sample_driven or board.status_period_s == pytest.approx(config.period_s)
            for slot, muscle in enumerate(board.muscles):
                node = proto.SLOTS_PER_BOARD * board.index + slot
                k = next((k for k, m in enumerate(config.muscles) if m.id == node), None)
                if k is None:
                    assert board.pretension_m[slot] < 0  # nothing to tension there
                    continue
                assert board.pretension_m[slot] == pytest.approx(c.alpha * c.spring_max_m[k], abs=1e-6)
                assert board.hold_position_m[slot] == pytest.approx(c.centre_m[k], abs=1e-6)
    finally:
        backend.close()
    assert {b["state"] for b in backend.health()["boards"].values()} == {"READY"}  # disarm confirmed at close


def test_a_status_frame_is_read_in_the_dbcs_units_at_the_robots_time(rig):
    """Position and spring in mm (DBC scale 0.001 and 0.01) -> metres -> the calibrated l and s: a
    known answer from two overridden readings, and each measurement stamped with the robot's clock."""
    loop, backend, emulator = rig
    run(loop, 0.5)
    calibration, readings = backend.calibration, []
    for position, spring in ((2.0, 10.0), (5.0, 12.5)):
        emulator.faults.status_override = {0: {"Position": position, "Spring": spring}}
        for _ in range(2):
            cycle = loop.step()
        readings.append(cycle.measurement)
    assert readings[1].time - readings[0].time == pytest.approx(2 * loop.config.period_s)  # the robot's clock
    dl = (readings[1].l[0] - readings[0].l[0]) * calibration.half_range_m[0]
    ds = (readings[1].s[0] - readings[0].s[0]) * calibration.spring_max_m[0]
    assert dl == pytest.approx(0.003, rel=1e-9) and ds == pytest.approx(0.0025, rel=1e-9)


def test_every_status_with_a_fault_bit_and_every_lost_frame_is_counted_exactly(rig):
    loop, backend, emulator = rig
    run(loop, 0.5)
    before = backend.health()["counters"]
    emulator.faults.status_override = {3: {"Faults": 1}}
    for _ in range(10):
        loop.step()
    emulator.faults.status_override = {}
    loop.step()  # reads the last of the ten
    assert backend.health()["counters"]["muscle_fault_bits"] - before.get("muscle_fault_bits", 0) == 10
    emulator.faults.status_override = {3: {"Sequence": 100}}
    for _ in range(3):
        loop.step()
    gaps = backend.health()["counters"]["sequence_gap"]
    emulator.faults.status_override = {3: {"Sequence": 104}}  # 101, 102, 103 lost
    for _ in range(3):
        loop.step()
    emulator.faults.status_override = {3: {"Sequence": 0}}  # a sample numbered 0, then repeated
    for _ in range(3):
        loop.step()
    repeats = backend.health()["counters"]["sequence_repeat"]
    loop.step()
    emulator.faults.status_override = {}
    assert backend.health()["counters"]["sequence_gap"] - gaps == 3 + 151  # and 104 -> 0: 105 .. 255 lost
    assert backend.health()["counters"]["sequence_repeat"] - repeats == 1


@pytest.mark.parametrize("sample_driven", [False, True])
def test_the_sync_sequence_wraps_without_a_hiccup(default_data, sample_driven):
    """16-bit Sync, 8-bit echo and status sequence: at 100 Hz the Sync wraps after 11 minutes, the
    status sequence every 2.56 s. Fast-forwarded to just before the wrap: nothing is stale or lost."""
    config = make_config(default_data, **{"backend.options.sample_driven": sample_driven})
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    run(loop, 0.5)
    backend._sync_seq += 256 * ((65536 - 100 - backend._sync_seq) // 256)  # the same echo, 100 cycles to go
    health = run(loop, 3.0)  # also more than 256 status frames per muscle
    assert health["counters"].get("stale_cycles", 0) == 0 and health["counters"].get("sequence_gap", 0) == 0
    assert loop.stats.invalid_cycles == 0 and loop.supervisor.state.value == "RUNNING"
    backend.close()


def test_a_board_told_something_while_armed_stays_armed(rig):
    """The configuration re-sent to an armed board (as after another board's reboot) is acknowledged;
    that acknowledgement does not make the host think the board disarmed."""
    loop, backend, emulator = rig
    run(loop, 0.5)
    backend.configure(1)
    health = run(loop, 0.5)
    assert health["boards"][1]["state"] == "ARMED" and health["boards"][1]["latched"] == 0
    assert loop.supervisor.state.value == "RUNNING"


def test_a_disarmed_board_trips_naming_its_state(rig):
    """A board that stops following (disarmed by a bring-up tool on the same bus) is no longer
    controlled: SAFE_HOLD, and the reason says which board and in which state (nothing latched: no more)."""
    loop, backend, emulator = rig
    run(loop, 0.5)
    backend.transport.send(backend.protocol.encode("Command", 1, Command=proto.CMD_DISARM, Muscle=0, Value=0))
    run(loop, 1.5)  # past the board's next heartbeat: what it says of itself, too
    assert emulator.boards[1].state == proto.READY and backend.faults() == ["board 1 READY"]
    assert loop.supervisor.state.value == "SAFE_HOLD" and loop.supervisor.reason == "board 1 READY"


def test_the_emulated_boards_send_what_the_protocol_says_how_often_it_says(rig):
    """Bus load as docs/can-protocol.md gives it: a status frame per muscle every status period (10 ms),
    a heartbeat per board every second; nothing more (a sniffer on the same virtual bus)."""
    loop, backend, emulator = rig
    run(loop, 0.5)
    sniffer = can.Bus(interface="virtual", channel=emulator.bus.channel_id)
    try:
        run(loop, 3.0)
        ids = []
        while (msg := sniffer.recv(timeout=0)) is not None:
            ids.append(msg.arbitration_id)
    finally:
        sniffer.shutdown()
    status = backend.protocol.message("Status", 0).frame_id
    heartbeat = backend.protocol.message("Heartbeat", 0).frame_id
    assert abs(ids.count(status) - 300) <= 1 and ids.count(heartbeat) == 3


@pytest.mark.parametrize("delay, used", [(0, True), (2, True), (3, False)])
def test_sample_driven_a_sample_is_used_up_to_stale_after_cycles_old(default_data, delay, used):
    """Sample-driven (the ``can`` backend's default), in lockstep a sample is one cycle old when read:
    delayed 2 more periods it is 3 old and used, 3 more it is 4 and never used (after those in flight)."""
    config = make_config(default_data, **{"backend.options.sample_driven": True})
    backend = create_backend(config)
    try:
        loop = ControlLoop(config, backend)
        run(loop, 0.5)
        backend.emulator.faults.delay_periods = delay
        valid = [bool(loop.step().measurement.valid.all()) for _ in range(15)]
        assert all(valid) if used else (valid[:3] == [True] * 3 and not any(valid[3:]))
    finally:
        backend.close()
