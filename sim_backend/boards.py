"""Emulated muscle boards: the firmware's behaviour on a python-can bus, driving the virtual arm.

Each board serves up to 4 muscles (muscle id = 4 * board + slot) and behaves as the protocol in
``configs/myoarm.dbc`` says: boot-up frame, volatile configuration pushed by the host, status at the
configured period, housekeeping, heartbeat, and the board-side safety: if host frames stop for longer
than the configured timeout, or an E-stop arrives, the board holds: each motor goes (speed-limited) to its
configured hold position (the posture where every tendon is at pretension), shortening further wherever
that would leave a spring below a third of pretension, so the arm is held and no tendon goes slack; and it latches a fault that only an explicit
CLEAR_FAULTS lifts. ``faults`` injects the failures tests need: dropped, delayed or corrupted frames,
silent boards, and ``reboot(board)``.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np

from drivers import protocol as proto
from drivers.protocol import Protocol
from sim_backend.arm import VirtualArm

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 1.0
AUX_EVERY = 10  # status periods
DEFAULT_TIMEOUT_S = 0.1
DEFAULT_STATUS_PERIOD_S = 0.01


@dataclass
class FaultInjection:
    """Failures of boards and wiring, applied to frames the boards send (seeded, deterministic)."""

    drop_probability: float = 0.0
    corrupt_probability: float = 0.0
    delay_periods: int = 0
    silent_boards: set[int] = field(default_factory=set)
    # A broken encoder or firmware: status signals reported for a muscle ID instead of the measured ones,
    # e.g. {0: {"Position": 300.0}}; an ID no config muscle has is sent too (a board with a motor the
    # config does not know).
    status_override: dict[int, dict[str, float]] = field(default_factory=dict)


@dataclass
class BoardFirmware:
    """One board's volatile state: everything here is lost on reset."""

    index: int
    muscles: list[int | None]  # model muscle index per slot
    state: int = proto.BOOT
    latched: int = 0
    timeout_s: float = DEFAULT_TIMEOUT_S
    status_period_s: float = DEFAULT_STATUS_PERIOD_S
    sample_on_sync: bool = False  # STATUS_PERIOD 0: sample and report on every Sync
    pretension_m: list[float | None] = field(default_factory=lambda: [None] * proto.SLOTS_PER_BOARD)
    hold_position_m: list[float] = field(default_factory=lambda: [0.0] * proto.SLOTS_PER_BOARD)
    mode: int = proto.MODE_HOLD
    setpoint_m: list[float] = field(default_factory=lambda: [0.0] * proto.SLOTS_PER_BOARD)
    enabled: bool = False
    sequence: list[int] = field(default_factory=lambda: [0] * proto.SLOTS_PER_BOARD)
    boot_time: float = 0.0
    dropped_commands: int = 0

    @property
    def configured(self) -> bool:
        return all(p is not None for m, p in zip(self.muscles, self.pretension_m) if m is not None)


class BoardEmulator:
    def __init__(
        self,
        arm: VirtualArm,
        bus: can.BusABC,
        bus_ids: list[int],
        home_m: np.ndarray,
        *,
        seed: int = 0,
        protocol: Protocol | None = None,
    ) -> None:
        """``bus_ids[i]``: the bus muscle id of the arm's muscle i; ``home_m[i]``: its encoder zero (a rest length)."""
        self.arm = arm
        self.bus = bus
        self.buses = [bus]
        self.protocol = protocol or Protocol()
        self.home_m = np.asarray(home_m, dtype=float)
        self.faults = FaultInjection()
        self._rng = np.random.default_rng(seed + 7919)
        self._delayed: deque[tuple[int, can.Message]] = deque()
        self._status_count = 0
        n_boards = max(proto.board_of(i) for i in bus_ids) + 1
        self.boards = [BoardFirmware(b, [None] * proto.SLOTS_PER_BOARD) for b in range(n_boards)]
        for model_index, bus_id in enumerate(bus_ids):
            self.boards[proto.board_of(bus_id)].muscles[proto.slot_of(bus_id)] = model_index
        self._last_host_frame = 0.0
        self._sync_echo = 0
        self._next_status = 0.0
        self._next_heartbeat = 0.0
        self._sample_due = False
        self._raw = arm.read()  # the boards' latest sample; sensors are read once per status period
        self._prev_position = self._raw.motor_position_m.copy()
        self.frames_received = 0

    # -- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        for board in self.boards:
            self._boot(board)

    def reboot(self, index: int) -> None:
        """Power-cycle one board: configuration lost, motors hold where they are, boot-up frame sent."""
        old = self.boards[index]
        self.boards[index] = BoardFirmware(index, old.muscles)
        self._boot(self.boards[index])

    def _boot(self, board: BoardFirmware) -> None:
        board.state, board.boot_time = proto.BOOT, self.arm.time
        self._send_heartbeat(board)
        board.state = proto.UNCONFIGURED

    # -- host frames -------------------------------------------------------------------------------
    def process(self) -> None:
        """Handle every frame waiting on the bus (never blocks)."""
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            self.frames_received += 1
            try:
                frame = self.protocol.decode(msg)
            except proto.FrameError:
                continue  # not for us, or garbage: firmware ignores it
            handler = getattr(self, f"_on_{frame.kind.lower()}", None)
            if handler is not None:
                handler(frame)

    def _host_seen(self) -> None:
        self._last_host_frame = self.arm.time

    def _on_estop(self, frame: proto.Frame) -> None:
        if frame.signals["Engage"]:
            for board in self.boards:
                self._latch(board, proto.FAULT_ESTOP, proto.LATCHED_ESTOP)

    def _on_sync(self, frame: proto.Frame) -> None:
        self._host_seen()
        self._sync_echo = int(frame.signals["Sequence"]) % 256
        for board in self.boards:
            board.enabled = bool(frame.signals["Enable"])
        self._sample_due = self.boards[0].sample_on_sync

    def _on_setpoints(self, frame: proto.Frame) -> None:
        self._host_seen()
        board = self.boards[frame.node] if frame.node < len(self.boards) else None
        if board is None:
            return
        if board.state != proto.ARMED:
            board.dropped_commands += 1
            return
        board.mode = int(frame.signals["Mode"])
        board.setpoint_m = [frame.signals[f"Setpoint{s}"] / 1000.0 for s in range(proto.SLOTS_PER_BOARD)]

    def _on_command(self, frame: proto.Frame) -> None:
        if frame.node >= len(self.boards):
            return
        board = self.boards[frame.node]
        command, slot, value = int(frame.signals["Command"]), int(frame.signals["Muscle"]), int(frame.signals["Value"])
        ok = True
        if command == proto.CMD_TIMEOUT and value > 0:
            board.timeout_s = value / 1000.0
        elif command == proto.CMD_PRETENSION and slot < proto.SLOTS_PER_BOARD:
            board.pretension_m[slot] = value / 1e6  # < 0: no tendon on this motor, hold its position
        elif command == proto.CMD_HOLD_POSITION and slot < proto.SLOTS_PER_BOARD:
            board.hold_position_m[slot] = value / 1e6
        elif command == proto.CMD_STATUS_PERIOD and value >= 0:
            board.sample_on_sync = value == 0
            if value > 0:
                board.status_period_s = value / 1e6
        elif command == proto.CMD_ARM:
            ok = board.configured and not board.latched and board.state in (proto.READY, proto.ARMED)
            if ok:
                board.state = proto.ARMED
                self._host_seen()
        elif command == proto.CMD_DISARM:
            if board.state == proto.ARMED:
                board.state = proto.READY
        elif command == proto.CMD_CLEAR_FAULTS:
            board.latched = 0
            if board.state in (proto.HOLD, proto.FAULT):
                board.state = proto.READY if board.configured else proto.UNCONFIGURED
        elif command == proto.CMD_REBOOT:
            self.reboot(board.index)
            return
        else:
            ok = False
        if board.state == proto.UNCONFIGURED and board.configured:
            board.state = proto.READY
        self._send(board, self.protocol.encode("Ack", board.index, Command=command, Result=0 if ok else 1,
                                               Value=value))

    # -- firmware tick -----------------------------------------------------------------------------
    def _latch(self, board: BoardFirmware, code: int, bit: int, muscle: int = 255) -> None:
        first = not board.latched & bit
        board.latched |= bit
        board.state = proto.HOLD
        if first:
            log.info("board %d latched fault %s", board.index, proto.FAULT_NAMES.get(code, code))
            self._send(board, self.protocol.encode("Fault", board.index, Code=code, Muscle=muscle, Detail=0))

    def _targets(self, position: np.ndarray, spring: np.ndarray) -> np.ndarray:
        """Each motor's target rest length (m) from its board's state and mode."""
        target = position + self.home_m  # default: hold where it is
        path = target + spring  # the muscle path length as the board can measure it
        for board in self.boards:
            following = board.state == proto.ARMED and board.enabled
            for slot, i in enumerate(board.muscles):
                if i is None:
                    continue
                pretension = board.pretension_m[slot]
                if following and board.mode == proto.MODE_POSITION:
                    target[i] = self.home_m[i] + board.setpoint_m[slot]
                elif following and board.mode == proto.MODE_DISPLACEMENT:
                    target[i] = path[i] - board.setpoint_m[slot]
                elif pretension is not None and pretension >= 0 and board.state != proto.UNCONFIGURED:
                    # Hold: the posture (where every tendon is at pretension), and wherever the arm is
                    # elsewhere never let a spring fall below a third of pretension (take up slack).
                    target[i] = min(self.home_m[i] + board.hold_position_m[slot], path[i] - pretension / 3)
        return target

    def advance(self, duration_s: float) -> None:
        """Run the firmware and the physics for ``duration_s``; send whatever falls due."""
        self.process()
        now = self.arm.time
        for board in self.boards:
            if board.state == proto.ARMED and now - self._last_host_frame > board.timeout_s:
                self._latch(board, proto.FAULT_HOST_TIMEOUT, proto.LATCHED_HOST_TIMEOUT)
        raw = self._raw
        self.arm.command(self._targets(raw.motor_position_m - self.home_m, raw.spring_deflection_m))
        self.arm.advance(duration_s)
        self._raw = self.arm.read()
        now = self.arm.time
        period = self.boards[0].status_period_s
        if self.boards[0].sample_on_sync:
            if self._sample_due:  # the sample of the Sync just received, after one tick of physics
                self._sample_due = False
                self._send_status(duration_s)
        elif now >= self._next_status - 1e-9:
            self._next_status = max(self._next_status + period, now + 0.5 * period)
            self._send_status(duration_s)
        if now >= self._next_heartbeat - 1e-9:
            self._next_heartbeat += HEARTBEAT_PERIOD_S
            for board in self.boards:
                self._send_heartbeat(board)
        self._release_delayed()

    # -- frames out --------------------------------------------------------------------------------
    def publish_status(self) -> None:
        """Send every muscle's status now (the boards sample at their period; this is one more sample)."""
        self._send_status(self.boards[0].status_period_s)

    def _send_status(self, since_s: float) -> None:
        raw = self._raw
        # Physical values as Python floats, clamped to the DBC's ranges (numpy scalars are slow in
        # cantools' scaling), so the frames can be encoded unchecked.
        position = np.clip(np.round((raw.motor_position_m - self.home_m) * 1000.0, 3), -524.0, 524.0).tolist()
        spring = np.minimum(np.round(raw.spring_deflection_m * 1000.0, 2), 327.0).tolist()
        speed = (raw.motor_position_m - self._prev_position) * (1000.0 / max(since_s, 1e-6))
        velocity = (4 * np.clip(np.rint(speed / 4), -128, 127).astype(int)).tolist()
        self._prev_position = raw.motor_position_m.copy()
        self._status_count += 1
        overrides = self.faults.status_override
        for board in self.boards:
            for slot, i in enumerate(board.muscles):
                node = proto.SLOTS_PER_BOARD * board.index + slot
                if i is not None:
                    board.sequence[slot] = (board.sequence[slot] + 1) % 256
                    signals = {"Position": position[i], "Spring": spring[i], "Velocity": velocity[i],
                               "Sequence": board.sequence[slot], "SyncEcho": self._sync_echo, "Faults": 0}
                elif node in overrides and node < self.protocol.n_muscles:  # a motor the config lacks
                    signals = {"Position": 0.0, "Spring": 15.0, "Velocity": 0, "Sequence": 0,
                               "SyncEcho": self._sync_echo, "Faults": 0}
                else:
                    continue
                if node in overrides:
                    signals |= overrides[node]
                self._send(board, self.protocol.encode("Status", node, checked=False, **signals), status=True)
            if self._status_count % AUX_EVERY == 0:
                tension = np.abs(self.arm.data.actuator_force)
                current = sum(float(tension[i]) for i in board.muscles if i is not None) * 100.0  # 0.1 A per N
                self._send(board, self.protocol.encode(
                    "Aux", board.index, Current=min(65535, int(current)), Temperature=35, Supply=24.0,
                    RxErrors=0, TxErrors=0, DroppedCommands=min(65535, board.dropped_commands)))

    def _send_heartbeat(self, board: BoardFirmware) -> None:
        uptime = min(6553.5, round(self.arm.time - board.boot_time, 1))
        self._send(board, self.protocol.encode("Heartbeat", board.index, State=board.state,
                                               LatchedFaults=board.latched, Uptime=uptime))

    def _send(self, board: BoardFirmware, msg: can.Message, status: bool = False) -> None:
        f = self.faults
        if board.index in f.silent_boards:
            return
        if f.drop_probability and self._rng.random() < f.drop_probability:
            return
        if status and f.corrupt_probability and self._rng.random() < f.corrupt_probability:
            msg = self._corrupt(msg)
        if status and f.delay_periods:
            self._delayed.append((self._status_count + f.delay_periods, msg))
            return
        self._transmit(msg)

    def _corrupt(self, msg: can.Message) -> can.Message:
        """Garbage as a broken transceiver or firmware bug would make it: short frames, junk IDs or bytes."""
        kind = self._rng.integers(3)
        if kind == 0:
            return can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:5], is_extended_id=False)
        if kind == 1:
            return can.Message(arbitration_id=0x7F0 + int(self._rng.integers(16)), data=msg.data, is_extended_id=False)
        # A flipped sign bit in the spring field (position taken from the DBC): an impossible tension.
        spring = self.protocol.message("Status", 0).get_signal_by_name("Spring")
        bit = spring.start + spring.length - 1
        junk = bytearray(msg.data)
        junk[bit // 8] ^= 1 << (bit % 8)
        return can.Message(arbitration_id=msg.arbitration_id, data=junk, is_extended_id=False)

    def _release_delayed(self) -> None:
        while self._delayed and self._delayed[0][0] <= self._status_count:
            self._transmit(self._delayed.popleft()[1])

    def _transmit(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError as exc:  # a real board drops the frame; so do we
            log.debug("board frame not sent: %s", exc)
