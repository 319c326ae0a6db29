"""The CAN backend: the muscle boards over any python-can bus (SocketCAN on the robot).

Per cycle ``read()`` drains the receive queue without waiting, decodes every frame through the DBC and
keeps the latest status per muscle; ``write()`` sends the host heartbeat (Sync) and one set-point frame
per board. Nothing arriving is trusted blindly: unknown IDs, wrong lengths and out-of-range values are
counted per reason and logged; sequence gaps are counted; a muscle whose status is older than
``stale_after_cycles`` reads as invalid (never silently reused). A board that reboots gets its
configuration again and stays disarmed until the operator calls ``arm()``. The bus itself is a
``drivers.transport.CanTransport``: send errors (ENOBUFS) and bus errors are counted and reported,
never raised into the loop, and a link that fails as a whole is reported by ``link_lost()`` (the loop
then ends the run in FAULT).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Callable, Literal

import can
import numpy as np
from pydantic import Field

from drivers import protocol as proto
from drivers.motorboard import (ExtraBus, MotorBoardBackend, MotorBoardOptions, bus_assignment, check_motor_ids,
                                plan_buses)
from drivers.protocol import Protocol
from drivers.transport import CanTransport, Waiting, open_bus
from myod.backend import Backend, Command, Measurement
from myod.registry import BackendEntry
from myod.calibration import Calibration
from myod.config import Config, ConfigError, ConfigModel
from myod.numeric import p50_p99_ms

log = logging.getLogger(__name__)



class DriverOptions(ConfigModel):
    """How the driver treats the boards; shared by the hardware and the embedded-simulator backends."""

    host_timeout_ms: int = Field(default=100, ge=10, le=1000,
                                 description="boards hold at pretension when host frames stop this long")
    stale_after_cycles: int = Field(default=3, ge=1, le=100, description="a muscle's status older than this is "
                                    "invalid (at most host_timeout_ms at the configured rate)")
    bringup_timeout_s: float = Field(default=30.0, gt=0, le=600, description="how long start-up waits for every "
                                     "board (boards powered after the PC), saying once a second which are missing")
    max_length_excursion: float = Field(default=1.5, gt=1, le=3, description="l beyond this (normalised; below -1 counted "
                                        "from -1 - safety.reflex_reach) is implausible")
    can_log: str | None = Field(default=None, description="write all traffic here (python-can writer by "
                                "extension: .log for cantools, .asc, .blf, .csv)")
    sample_driven: bool = Field(default=False, description="boards sample on each Sync (STATUS_PERIOD 0); read() "
                                "sends it and waits up to sample_wait_ms for this cycle's samples")
    sample_wait_ms: float = Field(default=3.0, ge=0.5, le=50, description="the longest read() waits for samples")


class CanOptions(DriverOptions):
    sample_driven: bool = Field(default=True, description="boards sample on each Sync (STATUS_PERIOD 0); read() "
                                "sends it and waits up to sample_wait_ms for this cycle's samples: the command "
                                "follows a fresh sample, not one up to a period old")
    interface: str = Field(default="socketcan", min_length=1, description="python-can interface name")
    channel: str = Field(default="can0", min_length=1, description="python-can channel, e.g. can0, vcan0")
    bitrate: int = Field(default=1_000_000, ge=10_000, le=1_000_000, description="classic CAN, bit/s")
    bus_kwargs: dict = Field(default_factory=dict, description="extra python-can arguments (e.g. host, port)")
    profile: Literal["myod", "motor-board"] = Field(default="myod", description="what the boards speak: myod's own "
                                                    "protocol (configs/myoarm.dbc) or the Myorobotics motor boards' "
                                                    "public API (drivers/motorboard.py)")
    motor_board: MotorBoardOptions | None = Field(default=None, description="with profile motor-board: IDs, "
                                                  "mechanics, the host loop (defaults if omitted)")
    extra_buses: list[ExtraBus] = Field(default_factory=list, max_length=7, description="profile motor-board: "
                                        "more interfaces, each with its muscles (the rest stay on channel)")


def calibration_from_config(config: Config) -> Calibration:
    missing = [m.name for m in config.muscles if m.calibration is None]
    if missing:
        raise ConfigError("\n".join(f"muscles[{config.muscle_names.index(n)}].calibration: required for the CAN "
                                    f"backend (muscle {n!r})" for n in missing))
    return Calibration.build([m.calibration.length_min_m for m in config.muscles],
                             [m.calibration.length_max_m for m in config.muscles],
                             [m.calibration.spring_max_m for m in config.muscles],
                             config.sensors.alpha, config.sensors.beta, reach=config.safety.reflex_reach)


class BoardLink:
    """What the host knows about one board."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.state: int | None = None
        self.latched = 0
        self.armed_by_operator = False
        self.waiting_for_rearm = False
        self.reboots = 0


class CanBackend(Backend):
    clear_grace_cycles = 50  # re-arming the boards after clear_fault takes a few frames

    def __init__(self, config: Config, bus: can.BusABC | None = None, options: DriverOptions | None = None,
                 calibration: Calibration | None = None, log_clock: Callable[[], float] | None = None) -> None:
        """``bus``, ``calibration``, ``log_clock``: given by a simulator (its virtual bus, the model's
        calibration, simulated time for the traffic log); else from the config and the wall clock."""
        self.config = config
        self.options = options or config.backend_options()
        self.protocol = Protocol()
        self.calibration = calibration or calibration_from_config(config)
        check_setpoint_range(self.calibration, config.muscle_names)
        if bus is None:
            bus = open_bus(self.options.interface, self.options.channel, self.options.bitrate,
                           self.options.bus_kwargs, self.options.bringup_timeout_s)
        self.transport = CanTransport(bus, channel_name=getattr(self.options, "channel", "can0"),
                                      can_log=self.options.can_log, clock=log_clock,
                                      lost_means="the boards hold on their own after host_timeout_ms")
        self.bus, self.counters, self._warn = bus, self.transport.counters, self.transport.warn
        self.ids = np.array([m.id for m in config.muscles])
        self.connected = np.array([m.connected for m in config.muscles])
        n = len(self.ids)
        self._index_of_id = {int(i): k for k, i in enumerate(self.ids)}
        self.boards = {b: BoardLink(b) for b in sorted({proto.board_of(int(i)) for i in self.ids})}
        self._raw = np.zeros((2, n))  # metres: [motor position; spring displacement]
        self._seq = np.full(n, -1)
        self._echo = np.zeros(n, dtype=int)  # the Sync sequence each muscle's latest sample followed
        self._last_cycle = np.full(n, -(10**9))
        self._cycle = 0
        self._sync_seq = 0
        self._time = 0.0
        # Reaction time: newest status frame of this cycle received -> last set point sent (seconds).
        self.reaction_times: deque[float] = deque(maxlen=10_000)
        self._newest_status = 0.0
        self._on_board = {b: np.array([proto.board_of(int(i)) == b for i in self.ids]) for b in self.boards}
        self._pump: Callable[[], None] = lambda: time.sleep(0.005)

    # -- bring-up ----------------------------------------------------------------------------------
    def start(self, pump: Callable[[], None] = lambda: time.sleep(0.005)) -> None:
        """Wait for every board's heartbeat and configure them (``begin`` arms them, right before the
        first cycle). Raises if a board stays silent.

        ``pump`` lets time pass while waiting (the embedded simulator advances its boards here).
        """
        self._pump = pump
        waiting = Waiting(self.options.bringup_timeout_s)
        while any(b.state is None for b in self.boards.values()):
            silent = [b.index for b in self.boards.values() if b.state is None]
            if waiting.expired:
                raise ConnectionError(f"no heartbeat from board(s) {silent} within {self.options.bringup_timeout_s:g} s")
            waiting.report(f"the heartbeat of board(s) {silent} on {self.transport.channel_name}")
            self._send(self.protocol.encode("Sync", None, Sequence=self._sync_seq, Enable=0))
            pump()
            self._drain()
        latched = {b.index: b.latched for b in self.boards.values() if b.latched}
        if latched:  # starting myod is the operator's explicit request to run again
            log.warning("boards report faults latched before start-up (%s): clearing them", latched)
            for link in self.boards.values():
                self._send(self.protocol.encode("Command", link.index, Command=proto.CMD_CLEAR_FAULTS, Muscle=0,
                                                Value=0))
        for board in self.boards.values():
            self.configure(board.index)

    def begin(self) -> None:
        """Arm the boards, right before the first cycle (``Backend.begin``): from here on they time out if
        the host's frames stop for host_timeout_ms, so nothing slow may come between this and the loop."""
        waiting = Waiting(self.options.bringup_timeout_s)
        attempts = 0
        while any(b.state != proto.ARMED for b in self.boards.values()):
            if waiting.expired:
                states = {b.index: proto.STATE_NAMES.get(b.state, b.state) for b in self.boards.values()}
                raise ConnectionError(f"boards did not arm within {self.options.bringup_timeout_s:g} s: {states}")
            if attempts % 20 == 0:  # (re-)send ARM to the boards not armed yet; their Ack confirms
                for board in self.boards.values():
                    if board.state != proto.ARMED:
                        self.arm(board.index)
            attempts += 1
            self._send(self.protocol.encode("Sync", None, Sequence=self._sync_seq, Enable=0))
            self._pump()
            self._drain()

    def configure(self, board: int) -> None:
        """Push the volatile configuration: host timeout, status period, pretension and hold position
        (the calibration centre, l = 0: the neutral posture) per muscle."""
        send = lambda command, muscle, value: self._send(self.protocol.encode(  # noqa: E731
            "Command", board, Command=command, Muscle=muscle, Value=int(value)))
        send(proto.CMD_TIMEOUT, 0, self.options.host_timeout_ms)
        send(proto.CMD_STATUS_PERIOD, 0, 0 if self.options.sample_driven else round(self.config.period_s * 1e6))
        pretension_m = self.calibration.alpha * self.calibration.spring_max_m
        for k, bus_id in enumerate(self.ids):
            if proto.board_of(int(bus_id)) == board:
                value = round(pretension_m[k] * 1e6) if self.connected[k] else -1
                send(proto.CMD_PRETENSION, proto.slot_of(int(bus_id)), value)
                send(proto.CMD_HOLD_POSITION, proto.slot_of(int(bus_id)), round(self.calibration.centre_m[k] * 1e6))
        for slot in range(proto.SLOTS_PER_BOARD):  # unused motors: hold their position
            if proto.SLOTS_PER_BOARD * board + slot not in self._index_of_id:
                send(proto.CMD_PRETENSION, slot, -1)

    def arm(self, board: int | None = None) -> None:
        """Operator action: let the board(s) follow set points again (after a reboot or a cleared fault)."""
        for link in self.boards.values():
            if board is None or link.index == board:
                self._send(self.protocol.encode("Command", link.index, Command=proto.CMD_ARM, Muscle=0, Value=0))
                link.armed_by_operator, link.waiting_for_rearm = True, False

    def clear_faults(self, board: int | None = None) -> None:
        """Clear the boards' latched faults and re-arm them (operator action)."""
        for link in self.boards.values():
            if board is None or link.index == board:
                self._send(self.protocol.encode("Command", link.index, Command=proto.CMD_CLEAR_FAULTS, Muscle=0,
                                                Value=0))
        self.arm(board)

    def faults(self) -> list[str]:
        found = ["CAN bus-off: no frame reaches the boards"] if self.transport.bus_off else []
        for link in self.boards.values():
            if link.waiting_for_rearm:
                found.append(f"board {link.index} rebooted: re-configured, waiting for the operator to re-arm")
            elif link.state != proto.ARMED:
                latched = ", ".join(proto.latched_names(link.latched))
                found.append(f"board {link.index} {proto.STATE_NAMES.get(link.state, link.state)}"
                             + (f" (latched {latched})" if latched else ""))
        return found

    def estop(self) -> None:
        self._send(self.protocol.encode("EStop", None, Engage=1))

    def link_lost(self) -> str | None:
        return self.transport.lost

    # -- the cycle ---------------------------------------------------------------------------------
    def read(self) -> Measurement:
        self._cycle += 1
        if self.options.sample_driven:
            self._sync_seq = (self._sync_seq + 1) % 65536
            self._send(self.protocol.encode("Sync", None, Sequence=self._sync_seq, Enable=1))
            self._await_samples()
        else:
            self._drain()
        # Fresh: arrived recently AND sampled recently (a delayed frame arrives on time but old).
        limit = self.options.stale_after_cycles
        age = (self._sync_seq - self._echo) % 256
        fresh = ((self._cycle - self._last_cycle) <= limit) & (age <= limit)
        stale = ~fresh & (self._cycle > limit)
        if stale.any():
            self.counters["stale_cycles"] += 1
            self._warn("stale", "stale status from muscle id(s) %s", self.ids[stale].tolist())
        l, s, x = self.calibration.normalise(self._raw)
        # Plausible: within the set-point envelope [-1 - reach, 1] widened by the excursion margin.
        margin = self.options.max_length_excursion - 1.0
        where = (self._raw[0] - self.calibration.centre_m) / self.calibration.half_range_m
        valid = fresh & (where <= 1.0 + margin) & (where >= -1.0 - self.calibration.reach - margin)
        for link in self.boards.values():
            if link.state != proto.ARMED:  # held by its board, not following us: not ours to control
                valid &= ~self._on_board[link.index]
        return Measurement(self._time, l, s, x, valid)

    def _await_samples(self) -> None:
        """This cycle's samples (echoing the Sync just sent) from every connected muscle, or until
        ``sample_wait_ms`` has passed (counted as ``late_samples``): bounded whatever the boards do."""
        want = self._sync_seq % 256
        deadline = time.perf_counter() + self.options.sample_wait_ms / 1000.0
        while True:
            self._drain()
            if ((self._echo == want) | ~self.connected).all():
                return
            if time.perf_counter() >= deadline:
                self.counters["late_samples"] += 1
                return
            time.sleep(0.0002)

    def write(self, command: Command) -> None:
        metres = self.calibration.setpoint_m(command.setpoint)
        if not self.options.sample_driven:  # sample-driven: read() sent this cycle's Sync
            self._sync_seq = (self._sync_seq + 1) % 65536
            self._send(self.protocol.encode("Sync", None, Sequence=self._sync_seq, Enable=1))
        for board in self.boards:
            signals = {f"Setpoint{s}": 0.0 for s in range(proto.SLOTS_PER_BOARD)}
            mode = proto.MODE_POSITION
            for slot in range(proto.SLOTS_PER_BOARD):
                k = self._index_of_id.get(proto.SLOTS_PER_BOARD * board + slot)
                if k is not None and math.isfinite(metres[k]):
                    signals[f"Setpoint{slot}"] = round(float(metres[k]) * 1000.0, 2)
                elif k is not None:  # never a NaN on the bus: that board holds at pretension instead
                    mode = proto.MODE_HOLD
                    self.transport.counters["nonfinite_setpoints"] += 1
            # In range by construction: set points are clamped to the calibration, which _check keeps
            # inside the DBC's set-point range.
            self._send(self.protocol.encode("Setpoints", board, checked=False, Mode=mode, **signals))
        if self._newest_status:
            self.reaction_times.append(time.time() - self._newest_status)
            self._newest_status = 0.0

    def advance(self, period_s: float) -> None:
        self._time += period_s

    def health(self) -> dict:
        return {
            "reaction_ms_p50_p99": p50_p99_ms(self.reaction_times),
            "counters": {reason: int(n) for reason, n in self.counters.items()},
            "bus_off": self.transport.bus_off,
            "boards": {b.index: {"state": proto.STATE_NAMES.get(b.state, b.state), "latched": b.latched,
                                 "reboots": b.reboots, "waiting_for_rearm": b.waiting_for_rearm}
                       for b in self.boards.values()},
        }

    def close(self, confirm_s: float = 0.2) -> None:
        """Disarm the boards (they hold at pretension, no fault latched), wait up to ``confirm_s`` for
        their acknowledgements (so ``health()`` tells what they said, not what they were told), then
        release the bus."""
        try:
            for link in self.boards.values():
                self._send(self.protocol.encode("Command", link.index, Command=proto.CMD_DISARM, Muscle=0, Value=0))
            deadline = time.monotonic() + confirm_s
            while self.transport.lost is None and time.monotonic() < deadline and \
                    any(link.state == proto.ARMED for link in self.boards.values()):
                self._pump()
                self._drain()
        finally:
            self.transport.close()

    # -- frames ------------------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        self.transport.send(msg)

    def _drain(self) -> None:
        for frame in self.transport.frames(self.protocol):
            self._handle(frame)

    def _handle(self, frame: proto.Frame) -> None:
        handler = getattr(self, f"_on_{frame.kind.lower()}", None)
        if handler is not None:
            handler(frame)

    def _on_status(self, frame: proto.Frame) -> None:
        k = self._index_of_id.get(frame.node)
        if k is None:
            self.counters["unknown_muscle"] += 1
            return
        seq = int(frame.signals["Sequence"])
        if self._seq[k] >= 0:
            gap = (seq - self._seq[k]) % 256
            if gap == 0:
                self.counters["sequence_repeat"] += 1
                return  # the same sample again: never counts as fresh
            if gap > 1:
                self.counters["sequence_gap"] += gap - 1
                self._warn("sequence_gap", "muscle %d: %d status frame(s) lost", frame.node, gap - 1)
        self._seq[k] = seq
        self._echo[k] = int(frame.signals["SyncEcho"])
        self._raw[0, k] = frame.signals["Position"] / 1000.0
        self._raw[1, k] = max(0.0, frame.signals["Spring"] / 1000.0)
        self._last_cycle[k] = self._cycle
        self._newest_status = max(self._newest_status, frame.timestamp)
        if frame.signals["Faults"]:
            self.counters["muscle_fault_bits"] += 1

    def _on_heartbeat(self, frame: proto.Frame) -> None:
        link = self.boards.get(frame.node)
        if link is None:
            self.counters["unknown_board"] += 1
            return
        state = int(frame.signals["State"])
        if state == proto.BOOT and link.state is not None:
            link.reboots += 1
            link.waiting_for_rearm = True
            log.error("board %d rebooted: configuration re-sent, waiting for the operator to re-arm", link.index)
            self.configure(link.index)
        link.state = proto.UNCONFIGURED if state == proto.BOOT else state
        link.latched = int(frame.signals["LatchedFaults"])

    def _on_ack(self, frame: proto.Frame) -> None:
        link = self.boards.get(frame.node)
        if link is None:
            return
        command, result = int(frame.signals["Command"]), int(frame.signals["Result"])
        if command == proto.CMD_ARM and result == 0:
            link.state, link.latched = proto.ARMED, 0
        elif command == proto.CMD_DISARM and result == 0 and link.state == proto.ARMED:
            link.state = proto.READY
        elif result != 0:
            self.counters["commands_rejected"] += 1
            log.warning("board %d rejected command %d", link.index, command)

    def _on_fault(self, frame: proto.Frame) -> None:
        link = self.boards.get(frame.node)
        code = int(frame.signals["Code"])
        self.counters[f"board_fault_{code}"] += 1
        if link is not None:
            link.state = proto.HOLD
        muscle = int(frame.signals["Muscle"])
        names = {m.id: m.name for m in self.config.muscles}
        where = "the whole board" if muscle == 255 else names.get(muscle, f"muscle id {muscle}")
        log.error("board %s fault %s (%s): holding at pretension until cleared (clear_fault: the TUI's c)", frame.node,
                  proto.FAULT_NAMES.get(code, f"code {code}"), where)


def _check(config: Config) -> None:
    calibration_from_config(config)
    options = config.backend_options()
    if options.profile == "motor-board":
        board = options.motor_board or MotorBoardOptions()
        check_motor_ids(config, board)
        bus_of = bus_assignment(config, [bus.muscles for bus in options.extra_buses])
        channels = [options.channel] + [b.channel for b in options.extra_buses]
        plan_buses(config, board, bus_of, options.bitrate, channels)
        return
    if options.motor_board is not None or options.extra_buses:
        raise ConfigError("backend.options.motor_board, extra_buses: only with profile: motor-board")
    check_driver(config)
    check_setpoint_range(calibration_from_config(config), config.muscle_names)


def check_setpoint_range(calibration: Calibration, names: list[str]) -> None:
    """Every set point the calibration allows (its length range and the reflex's reach below it) must be
    one the protocol can carry: refused here, not an encoding error in the middle of a run."""
    low, high = Protocol().signal_range("Setpoints", 0, "Setpoint0")
    lowest_mm = 1000 * (calibration.centre_m - (1.0 + calibration.reach) * calibration.half_range_m)
    highest_mm = 1000 * calibration.length_max_m
    bad = [f"muscles[{k}].calibration: muscle {name!r} may be set from {lowest_mm[k] / 1000:g} m (its length range "
           f"and the reflex's reach of safety.reflex_reach {calibration.reach:g} half ranges below it) to "
           f"{highest_mm[k] / 1000:g} m; the protocol carries set points within [{low / 1000:g}, {high / 1000:g}] m "
           "of the encoder zero"
           for k, name in enumerate(names) if not (low <= lowest_mm[k] and highest_mm[k] <= high)]
    if bad:
        raise ConfigError("\n".join(bad))


def check_driver(config: Config) -> None:
    """What the driver needs of any config: muscle ids on the bus, and staleness that means something."""
    options = config.backend_options()
    stale_ms = options.stale_after_cycles * config.period_s * 1000
    if stale_ms > options.host_timeout_ms:
        raise ConfigError(f"backend.options.stale_after_cycles: {options.stale_after_cycles} cycles is {stale_ms:g} ms "
                          f"at rate_hz {config.rate_hz:g}, longer than host_timeout_ms {options.host_timeout_ms}: "
                          "the boards would hold before the host noticed the silence")
    n = Protocol().n_muscles
    bad = [f"muscles[{k}].id: {m.id} is not on the bus (the DBC defines muscle ids 0..{n - 1})"
           for k, m in enumerate(config.muscles) if m.id >= n]
    if bad:
        raise ConfigError("\n".join(bad))


def _create(config: Config) -> Backend:
    options: CanOptions = config.backend_options()  # type: ignore[assignment]
    if options.profile == "motor-board":
        return create_motor_board_backend(config, options)
    return started(CanBackend(config))


def started(backend):
    """``backend.start()``, closing the backend (boards disarmed, duty 0) if bring-up fails or is stopped."""
    try:
        backend.start()
    except BaseException:
        backend.close()
        raise
    return backend


def create_motor_board_backend(config: Config, options: CanOptions) -> MotorBoardBackend:
    """The motor-board profile on the configured bus: no board-side timeout, so a lost link says who
    must stop the motors."""
    lost_means = "the motor boards keep their last duty: myod guard must stop them"
    transports = []
    try:
        for interface, channel, kwargs in [(options.interface, options.channel, options.bus_kwargs)] + \
                [(b.interface or options.interface, b.channel, b.bus_kwargs) for b in options.extra_buses]:
            bus = open_bus(interface, channel, options.bitrate, kwargs, options.bringup_timeout_s)
            log_file = options.can_log if not transports else None  # the main bus's traffic only
            transports.append(CanTransport(bus, channel_name=channel, can_log=log_file, lost_means=lost_means))
    except BaseException:
        for transport in transports:
            transport.close()
        raise
    backend = MotorBoardBackend(config, transports, options.motor_board or MotorBoardOptions(),
                                calibration_from_config(config),
                                bus_of=bus_assignment(config, [b.muscles for b in options.extra_buses]),
                                stale_after_cycles=options.stale_after_cycles,
                                bringup_timeout_s=options.bringup_timeout_s,
                                max_length_excursion=options.max_length_excursion, bitrate=options.bitrate)
    return started(backend)


def describe_bringup(config: Config) -> str:
    """What start-up will wait for, and how long (``myod check-config`` prints it)."""
    options: CanOptions = config.backend_options()  # type: ignore[assignment]
    channels = ", ".join([options.channel] + [b.channel for b in options.extra_buses])
    if options.profile == "motor-board":
        from drivers.motorboard import motor_ids

        ids = motor_ids(config, options.motor_board or MotorBoardOptions())
        what = (f"both status frames of {len(ids)} motor(s) (status IDs "
                f"{', '.join(f'0x{i.status:03x}' for i in ids)}) on {channels}")
    else:
        boards = sorted({proto.board_of(m.id) for m in config.muscles})
        what = f"the heartbeat of board(s) {boards} on {channels}"
    server = ""
    if options.interface == "socketcand":
        server = (f" (first for the socketcand server at {options.bus_kwargs.get('host', '127.0.0.1')}:"
                  f"{options.bus_kwargs.get('port', 29536)})")
    return f"start-up waits up to {options.bringup_timeout_s:g} s{server} for {what}"


def not_ready_to_drive(config: Config) -> str | None:
    """Motor-board profile: a connected motor whose signs or spring zero the config does not state (a new
    robot) is not driven by a closed loop: with a wrong sign the tension floor and the watchdog would read
    a tendon backwards."""
    options: CanOptions = config.backend_options()  # type: ignore[assignment]
    if options.profile != "motor-board":
        return None
    from drivers.motorboard import unmeasured_wiring

    unknown = unmeasured_wiring(config, options.motor_board or MotorBoardOptions())
    if not unknown:
        return None
    return (f"the signs and spring zero of {', '.join(unknown)} are not known (a new robot, or muscles "
            "missing from motor_board.direction, encoder_sign, spring_sign, spring_offset_ticks): measure them "
            f"with the arm on its stand, myod check-wiring --config FILE --write wiring.yaml, and set "
            "wiring_file: wiring.yaml in the config")


def missing_here(config: Config) -> list[str]:
    """Each SocketCAN bus of the config that cannot be opened on this machine, and why."""
    from drivers.transport import socketcan_problem

    options: CanOptions = config.backend_options()  # type: ignore[assignment]
    buses = [(options.interface, options.channel)] + [(b.interface or options.interface, b.channel)
                                                     for b in options.extra_buses]
    problems = [(channel, socketcan_problem(channel, options.bitrate)) for interface, channel in buses
                if interface == "socketcan"]
    return [f"backend.options: {channel}: {problem}" for channel, problem in problems if problem]


def _alpha_for_pretension(config: Config) -> float:
    options: CanOptions = config.backend_options()  # type: ignore[assignment]
    if options.profile != "motor-board":
        raise ConfigError("sensors.pretension_n: myod's boards report s, not newtons; give sensors.alpha")
    from drivers.motorboard import alpha_for_pretension

    return alpha_for_pretension(config, options.motor_board or MotorBoardOptions())


ENTRY = BackendEntry(options=CanOptions, factory=_create, check=_check, drives_hardware=True,
                     describe_bringup=describe_bringup, not_ready_to_drive=not_ready_to_drive, missing_here=missing_here,
                     alpha_for_pretension=_alpha_for_pretension)
