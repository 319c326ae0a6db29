"""The Myorobotics motor driver boards that exist, through their public CAN API (ipa320/myorobotics,
``myoMotorAPI_CAN``): the "motor-board" profile.

What the boards do (and do not): one command frame per motor, a float32 duty cycle in [-4000, 4000]
(open-loop PWM); two status frames per motor, at the status ID (float32 omega in encoder counts per
millisecond, int32 encoder position) and at the status ID + 1 (int16 motor current in mA, int16 spring
displacement in ticks of the magnetic strip, two unused uint16). No heartbeat, no timeout, no state
machine: a board keeps its last duty cycle until told otherwise. So myod closes the loops here, on the
host: per motor a position loop on tendon length with velocity feedback, a duty limit and a slew limit,
and the tension floor (never pay a tendon out below it) from the spring reading. Every exit path sends
duty 0 and waits for it to leave; ``myod guard`` covers the exits that cannot (SIGKILL, a hang).

The frames are described by a DBC made for the config's IDs (``motor_board_dbc``; ``myod dbc``), with
float signals declared as IEEE floats, so ``cantools decode`` reads a traffic log of this profile.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from typing import Callable, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from drivers.motor_safety import MotorLatches
from drivers.protocol import Protocol
from drivers.transport import CanTransport, Waiting
from myod.backend import Backend, Command, Measurement
from myod.calibration import Calibration
from myod.config import WIRING_TABLES, Config, ConfigError, ConfigModel
from myod.numeric import p50_p99_ms

log = logging.getLogger(__name__)

DUTY_MAX = 4000.0  # the API's full scale
HEARTBEAT_ID = 0x7F0  # the host heartbeat's default ID (myod's, not the boards' API)
BUS_LOAD_BUDGET = 0.5  # of the bitrate: room for error frames, retransmissions and a board faster than planned
HEARTBEAT_PERIOD_S = 0.02  # the host heartbeat's period (myod guard's silence, 50 ms, spans two and more)
IDLE_POLL_MIN_S = 0.00025  # between cycles, frames are taken in at most this often


# The Myorobotics host's spring fits, tendon force (N) from the strip's counts, lowest order first
# (FlexRayHardwareInterface.cpp of the Myorobotics/Roboy FlexRay host, its switch on springType; how they
# were measured is not documented). "soft" is commented there as the D-311 spring the MyoArm's muscles carry.
SPRING_TYPES: dict[str, list[float]] = {
    "myorobotics-soft": [0.0, 0.237536, -0.000032],
    "myorobotics-medium": [1.604382, 0.508932, -0.000117],
    "myorobotics-hard": [1.186483, 0.938377, -0.000274, 0.000001],
}


class MotorIds(ConfigModel):
    command: int = Field(ge=0, le=0x7FF, description="11-bit ID of the motor's command frame")
    status: int = Field(ge=0, le=0x7FE, description="11-bit ID of its first status frame (the second is +1)")


class MotorBoardOptions(ConfigModel):
    """The motor-board profile: IDs, the mechanics that turn counts and ticks into metres, the host loop."""

    command_base: int = Field(default=0x110, ge=0, le=0x7FF, description="muscle id k commands at this + k")
    status_base: int = Field(default=0x120, ge=0, le=0x7FE, description="muscle id k reports at this + 2k, +2k+1")
    ids: dict[str, MotorIds] = Field(default_factory=dict, description="per muscle name: IDs set on its board "
                                     "(overrides the bases)")
    counts_per_rev: int = Field(default=2000, ge=1, le=1_000_000, description="encoder counts per motor turn")
    gear_ratio: float = Field(default=53.0, gt=0, le=1000, description="motor turns per winch turn")
    winch_radius_m: float = Field(default=0.006, gt=0, le=0.1, description="radius the tendon winds on, m")
    spring_m_per_tick: float = Field(default=2e-5, gt=0, le=1e-2, description="spring displacement per strip tick")
    direction: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where a "
                                            "positive duty shortens the tendon (default +1: lengthens)")
    spring_force_poly: dict[str, list[float]] = Field(default_factory=dict, description="per muscle name: "
                                                      "force (N) as a polynomial in ticks, lowest order first")
    spring_type: dict[str, Literal[tuple(SPRING_TYPES)]] = Field(  # type: ignore[valid-type]
        default_factory=dict, description="per muscle name: one of the Myorobotics host's published spring fits "
        f"({', '.join(SPRING_TYPES)}; soft: the D-311) in place of spring_force_poly")
    encoder_sign: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where "
                                                    "the encoder counts down while a positive duty drives the "
                                                    "motor (leads or encoder wired the other way); the host "
                                                    "turns its counts and omega round")
    spring_sign: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where "
                                                   "the spring's strip counts down as the spring is compressed")
    spring_offset_ticks: dict[str, int] = Field(default_factory=dict, description="per muscle name: the strip's "
                                                "count with the spring slack (an incremental encoder counts from "
                                                "where the board powered up); the host subtracts it")
    kp_duty_per_m: float = Field(default=5e5, ge=0, le=1e9, description="position loop: duty per metre of error")
    kd_duty_per_m_s: float = Field(default=0.0, ge=0, le=1e7, description="velocity feedback: duty per m/s of "
                                   "tendon speed (the back-EMF already damps)")
    kff_duty_per_m_s: float = Field(default=1e4, ge=0, le=1e7, description="feedforward: duty per m/s of set-point "
                                    "speed (about full duty / no-load tendon speed)")
    duty_limit: float = Field(default=4000.0, gt=0, le=DUTY_MAX, description="largest |duty| the loop commands")
    duty_slew_per_cycle: float = Field(default=1000.0, gt=0, le=2 * DUTY_MAX, description="largest duty change "
                                       "per control cycle")
    stall_s: float = Field(default=0.2, gt=0, le=10, description="a motor driven (stall_duty or stall_current_ma) "
                           "that moves less than stall_motion_m for this long is latched at duty 0 (stalled, "
                           "unplugged, its encoder frozen)")
    stall_duty: float = Field(default=400.0, gt=0, le=DUTY_MAX, description="|duty| from which a motor must move")
    stall_current_ma: float = Field(default=1500.0, gt=0, le=32767, description="|current| from which a motor must "
                                    "move, mA")
    stall_motion_m: float = Field(default=2e-4, gt=0, le=0.01, description="tendon motion that counts as moving "
                                  "within stall_s, m")
    over_current_ma: float = Field(default=3500.0, gt=0, le=32767, description="|current| this high for "
                                   "over_current_s latches the motor at duty 0, mA")
    over_current_s: float = Field(default=0.2, gt=0, le=10, description="see over_current_ma")
    max_tendon_speed_m_s: float = Field(default=0.5, gt=0, le=10, description="faster than twice this, as the "
                                        "encoder's step or omega, is implausible: the motor is latched")
    status_hz: float | None = Field(default=None, gt=0, le=10_000, description="how often each board sends its "
                                    "two status frames (myod scan measures it; the API does not say); none: "
                                    "assumed the control rate. Plans the buses' load")
    max_bus_load: float = Field(default=BUS_LOAD_BUDGET, gt=0, le=0.9, description="the largest share of a bus's "
                                "bitrate the planned traffic may take (worst-case bit stuffing); a layout over it "
                                "is refused, naming a split that fits")
    heartbeat_id: int = Field(default=HEARTBEAT_ID, ge=0, le=0x7FF, description="11-bit ID of the host's heartbeat "
                              "(sequence and session) on every bus, by which myod guard knows the daemon; the "
                              "boards ignore it")
    exit_flush_s: float = Field(default=0.5, ge=0, le=5, description="after the final duty 0, wait this long so "
                                "that it leaves the adapter (the API waits 500 ms)")

    @field_validator("spring_force_poly")
    @classmethod
    def _cubic_at_most(cls, polys: dict[str, list[float]]) -> dict[str, list[float]]:
        for name, poly in polys.items():
            if not 1 <= len(poly) <= 4:
                raise ValueError(f"{name}: 1 to 4 coefficients (up to a cubic)")
        return polys

    @model_validator(mode="after")
    def _one_force_fit(self) -> "MotorBoardOptions":
        both = sorted(set(self.spring_type) & set(self.spring_force_poly))
        if both:
            raise ValueError(f"spring_type and spring_force_poly both give the force of {', '.join(both)}; keep one")
        return self

    def force_polys(self) -> dict[str, list[float]]:
        """Each muscle's force fit (N from counts): its spring type's, or its own polynomial."""
        return {name: SPRING_TYPES[kind] for name, kind in self.spring_type.items()} | self.spring_force_poly


class Mechanics:
    """The one place that turns a motor's counts and ticks into metres and newtons (and back)."""

    def __init__(self, options: MotorBoardOptions, names: list[str]) -> None:
        self.m_per_count = 2 * math.pi * options.winch_radius_m / (options.counts_per_rev * options.gear_ratio)
        self.direction = np.array([float(options.direction.get(n, 1)) for n in names])
        self.spring_m_per_tick = options.spring_m_per_tick
        self.encoder_sign = np.array([float(options.encoder_sign.get(n, 1)) for n in names])
        self.spring_sign = np.array([float(options.spring_sign.get(n, 1)) for n in names])
        self.spring_offset_ticks = np.array([float(options.spring_offset_ticks.get(n, 0)) for n in names])
        polys = options.force_polys()
        self._polys = {i: np.polynomial.Polynomial(polys[n]) for i, n in enumerate(names) if n in polys}

    def host_counts(self, counts: np.ndarray) -> np.ndarray:
        """Every motor's encoder counts (or omega) as the host counts them: up while a positive duty drives it."""
        return counts * self.encoder_sign

    def host_ticks(self, ticks: np.ndarray) -> np.ndarray:
        """Every spring's ticks as the host counts them: from 0 at a slack spring, up as it is compressed."""
        return (ticks - self.spring_offset_ticks) * self.spring_sign

    def position_m(self, counts: np.ndarray) -> np.ndarray:
        """Tendon rest length from the encoder zero (metres; + is longer)."""
        return counts * self.m_per_count * self.direction

    def velocity_m_s(self, counts_per_ms: np.ndarray) -> np.ndarray:
        return counts_per_ms * 1000.0 * self.m_per_count * self.direction

    def counts(self, position_m: np.ndarray) -> np.ndarray:
        return position_m / (self.m_per_count * self.direction)

    def spring_m(self, ticks: np.ndarray) -> np.ndarray:
        return np.maximum(0.0, ticks * self.spring_m_per_tick)

    @property
    def has_force_fit(self) -> bool:
        return bool(self._polys)

    def force_n(self, ticks: np.ndarray) -> dict[int, float]:
        """Spring force by muscle index, where a polynomial is configured."""
        return {i: float(poly(ticks[i])) for i, poly in self._polys.items()}


def alpha_for_pretension(config: Config, options: MotorBoardOptions) -> float:
    """``sensors.alpha`` for ``sensors.pretension_n``: each connected muscle's force fit solved for the strip
    count at which its spring pulls that force, as a fraction of its full scale. One alpha serves every
    muscle, so theirs must agree within 2 % (the same spring everywhere); ConfigError naming them if not,
    or if a muscle has no fit or cannot pull that force within its full scale."""
    from myod.config import spring_max_of

    force, polys, problems, alphas = config.sensors.pretension_n, options.force_polys(), [], {}
    for muscle in (m for m in config.muscles if m.connected):
        if muscle.name not in polys:
            problems.append(f"{muscle.name}: no force fit (motor_board.spring_type or spring_force_poly)")
            continue
        full_scale = spring_max_of(config, muscle) / options.spring_m_per_tick  # counts
        roots = (np.polynomial.Polynomial(polys[muscle.name]) - force).roots()
        counts = sorted(r.real for r in roots if abs(r.imag) < 1e-9 and 0 < r.real < full_scale)
        if not counts:
            problems.append(f"{muscle.name}: its spring does not pull {force:g} N within its full scale")
            continue
        alphas[muscle.name] = counts[0] / full_scale
    if alphas and max(alphas.values()) > 1.02 * min(alphas.values()):
        problems.append("the muscles' springs give different alphas (" + ", ".join(
            f"{name} {alpha:.3f}" for name, alpha in alphas.items()) + "): one alpha serves all; give sensors.alpha")
    if problems:
        raise ConfigError("sensors.pretension_n: " + "; ".join(problems))
    return float(np.mean(list(alphas.values())))


def unmeasured_wiring(config: Config, options: MotorBoardOptions) -> list[str]:
    """The connected muscles whose signs and spring zero the config does not state in every one of
    ``WIRING_TABLES`` (what ``myod check-wiring --write`` writes)."""
    return [m.name for m in config.muscles
            if m.connected and any(m.name not in getattr(options, table) for table in WIRING_TABLES)]


def motor_ids(config: Config, options: MotorBoardOptions) -> list[MotorIds]:
    """Each configured muscle's IDs: its own if given, else from the bases and its ``id`` (not validated
    here: ``check_motor_ids`` names the muscle whose base + id leaves 11 bits)."""
    return [options.ids.get(m.name) or MotorIds.model_construct(command=options.command_base + m.id,
                                                                 status=options.status_base + 2 * m.id)
            for m in config.muscles]


def check_motor_ids(config: Config, options: MotorBoardOptions) -> None:
    """Every ID on the bus belongs to one frame only; names in the per-muscle tables are muscles."""
    problems = [f"backend.options.motor_board.{table}.{name}: no such muscle"
                for table in ("ids", "direction", "spring_force_poly", "spring_type", "encoder_sign", "spring_sign",
                              "spring_offset_ticks")
                for name in getattr(options, table) if name not in config.muscle_names]
    owner: dict[int, str] = {options.heartbeat_id: "the host heartbeat's ID (motor_board.heartbeat_id)"}
    for muscle, ids in zip(config.muscles, motor_ids(config, options)):
        for frame_id, what in ((ids.command, "command"), (ids.status, "status"), (ids.status + 1, "status + 1")):
            if frame_id > 0x7FF:
                problems.append(f"muscles: {muscle.name}'s {what} ID 0x{frame_id:x} is beyond 11 bits")
            elif frame_id in owner:
                problems.append(f"muscles: {muscle.name}'s {what} ID 0x{frame_id:03x} is also {owner[frame_id]}")
            owner[frame_id] = f"{muscle.name}'s {what} ID"
    if problems:
        raise ConfigError("\n".join(problems))


def motor_board_dbc(names: list[str], ids: list[MotorIds], heartbeat_id: int = HEARTBEAT_ID) -> str:
    """The DBC text of the motor-board API for these muscles and IDs. Frames are named
    ``MotorCommand_M<k>``, ``MotorStatus_M<k>``, ``MotorAux_M<k>`` (k: the muscle's place in the config);
    a comment on each names the muscle. ``HostHeartbeat`` is myod's own (the boards ignore it): the
    daemon sends it every HEARTBEAT_PERIOD_S on every bus so that ``myod guard`` can tell it from any other sender."""
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: Host MotorBoard", "",
             f"BO_ {heartbeat_id} HostHeartbeat: 8 Host",
             ' SG_ Sequence : 0|32@1+ (1,0) [0|4294967295] "" MotorBoard',
             ' SG_ Session : 32|32@1+ (1,0) [0|4294967295] "" MotorBoard', ""]
    floats, comments = [], []
    for k, (name, i) in enumerate(zip(names, ids)):
        lines += [f"BO_ {i.command} MotorCommand_M{k}: 8 Host",
                  f' SG_ DutyCycle : 0|32@1- (1,0) [-{DUTY_MAX:g}|{DUTY_MAX:g}] "" MotorBoard',
                  ' SG_ Unused : 32|32@1- (1,0) [-1|1] "" MotorBoard', "",
                  f"BO_ {i.status} MotorStatus_M{k}: 8 MotorBoard",
                  ' SG_ Omega : 0|32@1- (1,0) [-100000|100000] "counts/ms" Host',
                  ' SG_ Position : 32|32@1- (1,0) [-2147483648|2147483647] "counts" Host', "",
                  f"BO_ {i.status + 1} MotorAux_M{k}: 8 MotorBoard",
                  ' SG_ Current : 0|16@1- (1,0) [-32768|32767] "mA" Host',
                  ' SG_ Spring : 16|16@1- (1,0) [-32768|32767] "ticks" Host',
                  ' SG_ Unused1 : 32|16@1+ (1,0) [0|65535] "" Host',
                  ' SG_ Unused2 : 48|16@1+ (1,0) [0|65535] "" Host', ""]
        floats += [f"SIG_VALTYPE_ {i.command} DutyCycle : 1;", f"SIG_VALTYPE_ {i.command} Unused : 1;",
                   f"SIG_VALTYPE_ {i.status} Omega : 1;"]
        comments += [f'CM_ BO_ {i.command} "duty cycle for muscle {name}";',
                     f'CM_ BO_ {i.status} "muscle {name}: encoder";', f'CM_ BO_ {i.status + 1} "muscle {name}: '
                     'current and spring";']
    header = ['CM_ "The Myorobotics motor driver boards\' public CAN API (myoMotorAPI_CAN): little-endian C '
              'structs, 1 Mbit/s, no timeout. Made by myod for one config\'s IDs.";',
              f'CM_ BO_ {heartbeat_id} "myod\'s host heartbeat (not the boards\' API): myod guard\'s proof that '
              'the daemon lives";']
    return "\n".join(lines + header + comments + [""] + floats) + "\n"


def plan_buses(config: Config, options: MotorBoardOptions, bus_of: list[int], bitrate: float,
               channels: list[str] | None = None) -> None:
    """Refuse a layout whose planned traffic takes more than ``options.max_bus_load`` of a bus, naming
    a split that fits (ConfigError). The boards report at ``options.status_hz``, else the control rate."""
    status_hz = options.status_hz or config.rate_hz
    budget = options.max_bus_load
    names = channels or [f"bus {i}" for i in range(max(bus_of) + 1)]
    loads = {bus: motor_board_bus_load(bus_of.count(bus), config.rate_hz, status_hz, bitrate)["load"]
             for bus in sorted(set(bus_of))}
    over = {bus: load for bus, load in loads.items() if load > budget}
    if not over:
        return
    fits = max((n for n in range(1, len(bus_of) + 1)
                if motor_board_bus_load(n, config.rate_hz, status_hz, bitrate)["load"] <= budget), default=0)
    where = ", ".join(f"{names[bus]} with {bus_of.count(bus)} motors {100 * load:.0f} %" for bus, load in over.items())
    if fits == 0:
        advice = "not even one motor per bus fits: lower the boards' status rate, or raise max_bus_load"
    else:
        buses = -(-len(bus_of) // fits)
        advice = (f"at most {fits} motor(s) per bus fit: {buses} buses for {len(bus_of)} motors "
                  "(backend.options.extra_buses)" + ("; more than the 8 buses myod drives: lower the status "
                                                      "rate, or raise max_bus_load" if buses > 8 else ""))
    raise ConfigError(f"backend.options.motor_board.max_bus_load: at {config.rate_hz:g} Hz with the boards "
                      f"reporting at {status_hz:g} Hz, {where} of {bitrate / 1e6:g} Mbit/s, over the "
                      f"{100 * budget:.0f} % budget; {advice}")


def motor_board_bus_load(n_motors: int, rate_hz: float, status_hz: float | None = None,
                         bitrate: float = 1e6) -> dict[str, float]:
    """Frames per second and worst-case load of this profile's traffic on one bus: per motor one 8-byte
    command per cycle and two 8-byte status frames per status period (by default the control rate); the
    host's heartbeat every HEARTBEAT_PERIOD_S (at most once a cycle)."""
    from drivers.protocol import frame_bits

    status_hz = rate_hz if status_hz is None else status_hz
    frames = n_motors * (rate_hz + 2 * status_hz) + min(rate_hz, 1.0 / HEARTBEAT_PERIOD_S)
    bits = frames * frame_bits(8)
    return {"frames_per_s": frames, "bits_per_s": bits, "load": bits / bitrate}


def profile_protocol(config: Config, options: MotorBoardOptions) -> Protocol:
    return Protocol(text=motor_board_dbc(config.muscle_names, motor_ids(config, options), options.heartbeat_id))


class ExtraBus(ConfigModel):
    """A further CAN interface and the muscles whose boards are on it (11 motors fill one bus at 100 Hz)."""

    interface: str | None = Field(default=None, description="python-can interface (default: the main bus's)")
    channel: str = Field(min_length=1, description="its python-can channel, e.g. can1")
    bus_kwargs: dict = Field(default_factory=dict, description="extra python-can arguments for it")
    muscles: list[str] = Field(min_length=1, description="the muscles whose motor boards are on this bus")


def bus_assignment(config: Config, groups: list[list[str]]) -> list[int]:
    """Each muscle's bus (0: the main one; i: the i-th extra), or ConfigError naming the key."""
    bus_of = [0] * len(config.muscles)
    problems = []
    for i, names in enumerate(groups, start=1):
        for name in names:
            if name not in config.muscle_names:
                problems.append(f"backend.options.extra_buses[{i - 1}].muscles: no such muscle {name!r}")
            elif bus_of[config.muscle_names.index(name)]:
                problems.append(f"backend.options.extra_buses[{i - 1}].muscles: {name} is on another bus already")
            else:
                bus_of[config.muscle_names.index(name)] = i
    if problems:
        raise ConfigError("\n".join(problems))
    return bus_of


class MotorBoardBackend(Backend):
    """The motor boards through one CAN transport or several (``bus_of[k]``: muscle k's), with the
    position loops on the host. Each bus is drained and written on its own; none waits for another.

    Each motor is also judged on its own (``drivers.motor_safety``): one whose readings are stale,
    rejected or implausible, or that does not move when driven, is latched at duty 0 until clear_fault,
    whatever the daemon's state; the other motors go on (the loop holds them at pretension)."""

    FOREIGN_HOLD_CYCLES = 100  # another sender's commands are reported for this long after the last one

    def __init__(self, config: Config, transports: CanTransport | list[CanTransport], options: MotorBoardOptions,
                 calibration: Calibration, *, bus_of: list[int] | None = None, stale_after_cycles: int = 3,
                 bringup_timeout_s: float = 30.0, max_length_excursion: float = 1.5,
                 clock: Callable[[], float] = time.monotonic, session: int | None = None,
                 bitrate: float = 1e6) -> None:
        """``clock`` tells a late cycle (the heartbeat follows at once): the wall clock on a bus, a
        simulator's own time in lockstep. ``session``: the heartbeat's, random unless given (lockstep)."""
        self.transports = transports if isinstance(transports, list) else [transports]
        self.transport = self.transports[0]
        self._bus_of = list(bus_of) if bus_of is not None else [0] * len(config.muscles)
        self.config, self.options, self.calibration = config, options, calibration
        self.protocol = profile_protocol(config, options)
        self.mechanics = Mechanics(options, config.muscle_names)
        self.connected = np.array([m.connected for m in config.muscles])
        n = len(config.muscles)
        self.stale_after_cycles, self.bringup_timeout_s = stale_after_cycles, bringup_timeout_s
        self.max_length_excursion = max_length_excursion
        self.latches = MotorLatches(config.muscle_names, options, self.mechanics.m_per_count, config.period_s,
                                    stale_after_cycles)
        self._counts = np.zeros(n)
        self._omega = np.zeros(n)  # counts per ms
        self._current_ma = np.zeros(n)
        self.current_ma_peak = np.zeros(n)  # the largest |current| each motor reported (health)
        self._ticks = np.zeros(n)
        # The boards' own counts, before the host's signs and zeros: stored per frame, turned into the
        # host's view (_counts, _omega, _ticks) once per drain for all motors.
        self._board_counts = np.zeros(n)
        self._board_omega = np.zeros(n)
        self._board_ticks = np.zeros(n)
        self._seen = np.full((2, n), -(10**9))  # cycle of the latest frame of each kind
        self._cycle = 0
        self._time = 0.0
        self.duty = np.zeros(n)
        self._target_m = np.zeros(n)
        self._valid = np.ones(n, dtype=bool)
        alpha, fraction = config.sensors.alpha, config.safety.slack_tension_fraction
        self._floor_m = calibration.spring_max_m * alpha * min(1.0, 2 * fraction)  # the watchdog's release level
        # ... and its over-tension level: no motor winds a tendon in above it, whatever its encoder says.
        self._ceiling_m = calibration.spring_max_m * (config.safety.over_tension_level + alpha)
        self._spring_fraction_per_tick = options.spring_m_per_tick / calibration.spring_max_m
        self._probing = False  # from start_probe until rewire: the rules that read through the signs are off
        self._duty_step = options.duty_slew_per_cycle
        self._estopped = False
        self._newest_status = 0.0
        self._session = int.from_bytes(os.urandom(4), "little") if session is None else session
        self._heartbeat_seq = 0
        self._beat_every = max(1, round(HEARTBEAT_PERIOD_S * config.rate_hz))  # cycles
        self._clock, self._last_write_time = clock, -1e9
        self._silent_bus_cycles = max(stale_after_cycles + 1, round(config.rate_hz))  # a second: the bus is lost
        self._foreign: dict[str, tuple[int, set[str]]] = {}  # bus -> (cycle of the last, muscles commanded)
        # The newest status to the read's end, and to the command sent from it:
        self.sample_ages, self.command_ages = deque(maxlen=10_000), deque(maxlen=10_000)
        self.tracking_errors_m: deque[np.ndarray] = deque(maxlen=1000)
        self._saturated_cycles = 0
        self._cycles_written = 0
        self._pump: Callable[[], None] = lambda: time.sleep(0.005)
        self._bitrate = bitrate
        self._status_frames = 0  # MotorStatus frames received: the boards' real rate, measured in the run
        self._rate_window: tuple[float, int] | None = None
        self.status_hz_measured: float | None = None

    # -- bring-up --------------------------------------------------------------------------------
    def start(self, pump: Callable[[], None] = lambda: time.sleep(0.005)) -> None:
        """Command duty 0 to every motor and wait until each one's two status frames arrive."""
        self._pump = pump
        waiting, next_zero = Waiting(self.bringup_timeout_s), 0.0
        while (self._seen < 0).any():
            silent = [self.config.muscle_names[k] for k in np.flatnonzero((self._seen < 0).any(axis=0))]
            if waiting.expired:
                refused = [self.latches.reasons[self.config.muscle_names.index(name)] for name in silent]
                why = next((f"; their frames came but were refused: the motor of {name} {reason}"
                            for name, reason in zip(silent, refused) if reason), "")
                raise ConnectionError(f"no status from motor board(s) of {', '.join(silent)} within "
                                      f"{self.bringup_timeout_s:g} s (IDs: myod dbc --config FILE){why}")
            waiting.report(f"the status of the motor(s) of {', '.join(silent)}")
            if time.monotonic() >= next_zero:  # duty 0 to every motor, 50 times a second while waiting
                self._send_duty(np.zeros(len(self.duty)))
                next_zero = time.monotonic() + 0.02
            pump()
            self._drain()
        self._target_m = self.mechanics.position_m(self._counts)
        self._foreign.clear()  # a guard's zeros before the daemon's first heartbeat are expected

    # -- the cycle -------------------------------------------------------------------------------
    def read(self) -> Measurement:
        self._cycle += 1
        self._drain()
        if self._newest_status:
            self.sample_ages.append(time.time() - self._newest_status)
        raw = np.vstack([self.mechanics.position_m(self._counts), self.mechanics.spring_m(self._ticks)])
        l, s, x = self.calibration.normalise(raw)
        fresh = ((self._cycle - self._seen) <= self.stale_after_cycles).all(axis=0)
        if (~fresh & (self._cycle > self.stale_after_cycles)).any():
            self.transport.counters["stale_cycles"] += 1
        margin = self.max_length_excursion - 1.0
        where = (raw[0] - self.calibration.centre_m) / self.calibration.half_range_m
        low, high = -1.0 - self.calibration.reach - margin, 1.0 + margin
        # Beyond the plausible excursion a reading is not for the controller (a motor overshooting the
        # reflex's reach); a whole range beyond it, no motor can be: the encoder is wrong, latch.
        self.latches.check_readings(self._cycle, self._seen, self._counts, self._omega, where, (low - 2.0, high + 2.0))
        if not self._probing:  # (the probe of the springs' signs and zeros reads them raw)
            self.latches.check_springs(self._ticks * self._spring_fraction_per_tick)
        self._valid = fresh & ~self.latches.latched  # what the host loop may close on
        plausible = (where >= low) & (where <= high)
        return Measurement(self._time, l, s, x, self._valid & plausible)

    def write(self, command: Command) -> None:
        """The host's position loop: duty from the error to the set point, velocity feedback, limits; a
        latched motor, or one whose readings are not valid this cycle, gets duty 0 (the loop never closes
        on a reading it has marked bad)."""
        target = self.calibration.setpoint_m(command.setpoint)
        position = self.mechanics.position_m(self._counts)
        velocity = self.mechanics.velocity_m_s(self._omega)
        error = target - position
        o = self.options
        # Positive "lengthening duty" pays the tendon out; the board's sign is the mechanics' direction.
        target_speed = (target - self._target_m) / self.config.period_s
        lengthen = o.kp_duty_per_m * error - o.kd_duty_per_m_s * velocity + o.kff_duty_per_m_s * target_speed
        duty = np.clip(lengthen * self.mechanics.direction, -o.duty_limit, o.duty_limit)
        duty = self.duty + np.clip(duty - self.duty, -self._duty_step, self._duty_step)
        # The tension floor (never pay out a slack tendon) and ceiling (never wind in an over-stretched
        # one), from the spring's own sensor whatever the encoder says; what they forbid stops at once, not
        # at the slew rate.
        spring = self.mechanics.spring_m(self._ticks)
        paying_out = duty * self.mechanics.direction
        duty[((spring < self._floor_m) & (paying_out > 0)) | ((spring > self._ceiling_m) & (paying_out < 0))] = 0.0
        self.latches.check_drive(duty, self._current_ma)
        duty[~self._valid | self.latches.latched | ~self.connected] = 0.0  # (NaN: _send_duty sends 0)
        if self._estopped:
            duty[:] = 0.0
        # Every HEARTBEAT_PERIOD_S of cycles, and whenever the loop was late: a guard must never see this
        # cycle's commands after a silence without the heartbeat before them.
        now = self._clock()
        late = now - self._last_write_time > HEARTBEAT_PERIOD_S
        self._last_write_time = now
        self._send_duty(duty, beat=late or self._cycle % self._beat_every == 0)
        self._target_m = np.where(np.isfinite(target), target, position)
        self.tracking_errors_m.append(np.abs(error[self.connected & self._valid]))
        self._cycles_written += 1
        self._saturated_cycles += bool((np.abs(duty) >= 0.999 * o.duty_limit).any())
        if self._newest_status:
            self.command_ages.append(time.time() - self._newest_status)
            self._newest_status = 0.0

    def advance(self, period_s: float) -> None:
        self._time += period_s
        second = round(self.config.rate_hz)  # the rate is measured over the run's second second
        if self._cycle in (second, 2 * second):
            self._measure_status_rate()

    def _measure_status_rate(self) -> None:
        """How often the boards really report, from the frames of one second of the run (the API does not
        say; the bus plan assumed ``motor_board.status_hz`` or the control rate). Logged once; a warning,
        naming the key and the split, when the measured traffic is over the load budget."""
        now = self._clock()
        if self._rate_window is None:
            self._rate_window = (now, self._status_frames)
            return
        began, frames = self._rate_window
        motors = int(self.connected.sum()) or len(self.duty)
        if now <= began:
            return
        self.status_hz_measured = (self._status_frames - frames) / (now - began) / motors
        planned = self.options.status_hz or self.config.rate_hz
        loads = {self.transports[bus].channel_name: motor_board_bus_load(
            self._bus_of.count(bus), self.config.rate_hz, self.status_hz_measured, self._bitrate)["load"]
            for bus in sorted(set(self._bus_of))}
        over = {bus: load for bus, load in loads.items() if load > self.options.max_bus_load}
        said = (f"the motor boards report at {self.status_hz_measured:.0f} Hz each (measured; the bus plan "
                f"assumed {planned:g} Hz): " + ", ".join(f"{bus} {100 * load:.0f} %" for bus, load in loads.items())
                + f" of {self._bitrate / 1e6:g} Mbit/s")
        if over:
            log.warning("%s, over the %.0f %% budget: frames will be late or lost. Set "
                        "backend.options.motor_board.status_hz: %.0f and myod check-config names a split "
                        "(extra_buses)", said, 100 * self.options.max_bus_load, self.status_hz_measured)
        else:
            log.info("%s", said)

    # -- bring-up probes (myod check-wiring) -----------------------------------------------------
    def board_readings(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The newest encoder counts, spring ticks and validity as the boards sent them (before the
        host's signs and zeros): what a probe of those signs must look at. Call after ``read``."""
        return self._board_counts.copy(), self._board_ticks.copy(), self._valid.copy()

    def start_probe(self) -> None:
        """A probe of the signs and zeros begins (``write_duty`` cycles): until ``rewire``, the rules that read
        the springs and encoders through them (the spring's range, the runaway rule) do not judge."""
        self._probing = True

    def write_duty(self, duty: np.ndarray) -> None:
        """An open-loop duty per motor, in the boards' own sign, for a probe of what ``write`` assumes
        (the signs, the spring's zero). The rules that do not depend on them hold as in ``write``: the
        duty limit and slew, stale, rejected or implausible readings, stall and over-current latch the
        motor at duty 0, an E-stop stops all; the tension floor and ceiling and the runaway rule, which
        read the springs and encoders through those signs, are the probe's to keep (by travel bounds)."""
        o = self.options
        duty = np.clip(np.nan_to_num(np.asarray(duty, dtype=float)), -o.duty_limit, o.duty_limit)
        duty = self.duty + np.clip(duty - self.duty, -self._duty_step, self._duty_step)
        self.latches.check_drive(duty, self._current_ma, runaway=not self._probing)
        duty[~self._valid | self.latches.latched | ~self.connected] = 0.0
        if self._estopped:
            duty[:] = 0.0
        self._send_duty(duty)
        self._target_m = self.mechanics.position_m(self._counts)

    def rewire(self, options: MotorBoardOptions) -> None:
        """Take the signs and zeros of ``options`` (the ones check-wiring measured) from the next cycle on:
        the same boards, seen the way they really count."""
        self.options, self.mechanics = options, Mechanics(options, self.config.muscle_names)
        self._probing = False
        self._to_host()
        self.latches.reframe()  # the same motion seen through new signs is no jump and no runaway
        self._target_m = self.mechanics.position_m(self._counts)

    def tension_n(self, s: np.ndarray) -> np.ndarray | None:
        """From ``motor_board.spring_force_poly`` (strip counts to newtons), where one is configured: the
        counts are s turned back into the spring's metres (``calibration.spring_max_m``)."""
        if not self.mechanics.has_force_fit:
            return None
        cal = self.calibration
        ticks = (np.asarray(s, dtype=float) + cal.alpha) * cal.spring_max_m / self.mechanics.spring_m_per_tick
        tension = np.full(len(ticks), np.nan)
        for k, force in self.mechanics.force_n(ticks).items():
            tension[k] = force
        return tension

    def faults(self) -> list[str]:
        found = [f"CAN bus-off on {t.channel_name}: no frame reaches its boards" for t in self.transports if t.bus_off]
        found += self.latches.faults()
        found += [f"motor commands from another sender on {bus} for {', '.join(sorted(names))} (another host, "
                  "myod jog or myod guard): two masters drive these motors" for bus, (cycle, names) in
                  self._foreign.items() if self._cycle - cycle <= self.FOREIGN_HOLD_CYCLES]
        return found

    def link_lost(self) -> str | None:
        """A transport that failed, or a bus on which no motor has reported for a second (its adapter or
        cable gone on the receive side, where sending may still seem to work): the run ends in FAULT."""
        lost = next((t.lost for t in self.transports if t.lost is not None), None)
        if lost is None and self._cycle > self._silent_bus_cycles:
            newest = self._seen.max(axis=0)
            for i, transport in enumerate(self.transports):
                on_bus = [k for k, b in enumerate(self._bus_of) if b == i]
                if on_bus and self._cycle - newest[on_bus].max() > self._silent_bus_cycles:
                    return (f"robot link lost (receive: nothing from any motor for "
                            f"{self._silent_bus_cycles * self.config.period_s:g} s on {transport.channel_name}): the "
                            "motor boards keep their last duty: myod guard must stop them")
        return lost

    def estop(self) -> None:
        """These boards have no E-stop of their own: duty 0 to every motor, at once and every cycle until
        the operator clears it (the gearbox then holds the tendons where they are)."""
        self._estopped = True
        self._send_duty(np.zeros(len(self.duty)))

    def clear_faults(self) -> None:
        self._estopped = False
        self.latches.clear()
        self._foreign = {bus: seen for bus, seen in self._foreign.items()
                         if self._cycle - seen[0] <= 1}  # a sender still active is reported again at once

    def health(self) -> dict:
        errors = np.concatenate(self.tracking_errors_m) * 1e3 if self.tracking_errors_m else np.zeros(0)
        names = self.config.muscle_names
        return {
            "profile": "motor-board",
            "status_hz_measured": None if self.status_hz_measured is None else round(self.status_hz_measured, 1),
            "sample_age_ms_p50_p99": p50_p99_ms(self.sample_ages),
            "command_age_ms_p50_p99": p50_p99_ms(self.command_ages),
            "duty_saturation_fraction": round(self._saturated_cycles / max(1, self._cycles_written), 4),
            "tracking_error_mm_rms_max": [round(float(np.sqrt(np.mean(errors ** 2))), 3),
                                          round(float(errors.max()), 3)] if errors.size else None,
            "current_ma_peak": {names[k]: int(self.current_ma_peak[k]) for k in np.flatnonzero(self.connected)},
            "latched_motors": {names[k]: r for k, r in enumerate(self.latches.reasons) if r is not None},
            "latches": self.latches.latch_count,
            "counters": {reason: int(n) for t in self.transports for reason, n in t.counters.items()},
            "bus_off": any(t.bus_off for t in self.transports),
            "estopped": self._estopped,
        } | ({"buses": {t.channel_name: {"muscles": self._bus_of.count(i), "counters": dict(t.counters)}
                        for i, t in enumerate(self.transports)}} if len(self.transports) > 1 else {})

    def close(self) -> None:
        """Duty 0 to every motor, several times, then wait ``exit_flush_s`` so it leaves the adapter."""
        try:
            zero = np.zeros(len(self.duty))
            for _ in range(3):
                self._send_duty(zero)
            deadline = time.monotonic() + self.options.exit_flush_s
            while time.monotonic() < deadline and self.link_lost() is None:
                self._pump()
                self._drain()
        finally:
            for transport in self.transports:
                transport.close()

    # -- frames ----------------------------------------------------------------------------------
    def _send_duty(self, duty: np.ndarray, beat: bool = True) -> None:
        """Duty to every motor (NaN never leaves: a non-finite duty is sent as 0), after the heartbeat on
        every bus when ``beat`` (each cycle's write: every HEARTBEAT_PERIOD_S)."""
        duty = np.where(np.isfinite(duty), np.clip(duty, -DUTY_MAX, DUTY_MAX), 0.0)
        self.duty = duty
        frames: list[list] = [[] for _ in self.transports]  # per bus, in order, one write each
        if beat:
            self._heartbeat_seq = (self._heartbeat_seq + 1) & 0xFFFFFFFF
            frame = self.protocol.encode("HostHeartbeat", None, checked=False, Sequence=self._heartbeat_seq,
                                         Session=self._session)
            for bus in frames:
                bus.append(frame)
        for k, value in enumerate(duty):
            frames[self._bus_of[k]].append(self.protocol.encode("MotorCommand", k, checked=False,
                                                                DutyCycle=float(value), Unused=0.0))
        for transport, bus in zip(self.transports, frames):
            transport.send_many(bus)

    def idle(self, until: float, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        """Between cycles, the frames are taken in once a status period (boards reporting at 1 kHz send
        22 frames a millisecond for 11 motors): the cycle's read then finds one period's worth, not a
        cycle's, and takes 0.1 ms, not 2 (tools/bench.py). What comes now counts for the next cycle."""
        status_hz = self.status_hz_measured or self.options.status_hz or self.config.rate_hz
        poll = max(IDLE_POLL_MIN_S, 1.0 / status_hz)
        while until - clock() > poll:
            sleep(poll)
            for transport in self.transports:  # (the host's view of them: when the read has them all)
                self._drain_one(transport, self._cycle + 1)
        sleep(max(0.0, until - clock()))

    def _drain(self) -> None:
        for transport in self.transports:
            self._drain_one(transport, self._cycle)
        self._to_host()

    def _to_host(self) -> None:
        mechanics = self.mechanics
        self._counts = mechanics.host_counts(self._board_counts)
        self._omega = mechanics.host_counts(self._board_omega)
        self._ticks = mechanics.host_ticks(self._board_ticks)

    def _rejected(self, error) -> None:  # noqa: ANN001 - a FrameError
        if error.node is not None and error.kind in ("MotorStatus", "MotorAux"):
            self.latches.rejected(error.node, str(error))

    def _drain_one(self, transport: CanTransport, cycle: int) -> None:
        for frame in transport.frames(self.protocol, self._rejected):
            k = frame.node
            if frame.kind == "MotorStatus":
                self._board_omega[k] = frame.signals["Omega"]
                self._board_counts[k] = frame.signals["Position"]
                self._seen[0, k] = cycle
                self._status_frames += 1
                self._newest_status = max(self._newest_status, frame.timestamp)
            elif frame.kind == "MotorAux":
                self._current_ma[k] = frame.signals["Current"]
                self._board_ticks[k] = frame.signals["Spring"]
                self.current_ma_peak[k] = max(self.current_ma_peak[k], abs(self._current_ma[k]))
                self._seen[1, k] = cycle
            elif frame.kind == "MotorCommand":  # another host's (myod guard, jog, a second daemon): never ours
                transport.counters["foreign_commands"] += 1
                self._note_foreign(transport.channel_name, self.config.muscle_names[k])
            elif frame.signals["Session"] != self._session:  # another daemon's heartbeat
                transport.counters["foreign_heartbeats"] += 1
                self._note_foreign(transport.channel_name, "another daemon's heartbeat")

    def _note_foreign(self, bus: str, what: str) -> None:
        """Another sender on ``bus``: a fault while it lasts (and FOREIGN_HOLD_CYCLES after), logged once."""
        cycle, seen = self._foreign.get(bus, (None, set()))
        if cycle is None or self._cycle - cycle > self.FOREIGN_HOLD_CYCLES:
            log.warning("motor commands from another sender on %s (%s)", bus, what)
            seen = set()
        self._foreign[bus] = (self._cycle, seen | {what})
