"""Emulated Myorobotics motor driver boards (the motor-board profile) on the virtual arm.

What ``drivers.motorboard`` drives on the robot: per motor a command frame (float32 duty cycle in
[-4000, 4000], open-loop PWM) in, two status frames (omega in counts per ms and encoder counts; current
in mA and spring ticks) out, at ``status_period_s``; no heartbeat, no timeout. The motors are DC motors
with a gearbox and a winch: supply voltage times duty, winding resistance, back-EMF, a current limit,
Coulomb and viscous friction, and the tendon's tension as load. With duty 0 the H-bridge brakes (the
winding is shorted): a tendon at pretension is held by friction, a strongly loaded one creeps out
slowly. Integrated at the physics' 1 ms, the motor position driving the arm's tendon rest length.
"""

from __future__ import annotations

import logging
from typing import Literal
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np
from pydantic import Field

from drivers.motorboard import DUTY_MAX, Mechanics
from drivers.protocol import FrameError, Protocol
from myod.config import ConfigModel
from sim_backend.arm import VirtualArm

log = logging.getLogger(__name__)
TICK_S = 0.001
ENCODER_JUMP_COUNTS = 1_000_000


@dataclass
class InjectedFault:
    """A board fault from ``start_s`` after the host's first command for ``duration_s`` (``myod sim
    --fault``): what the host
    side must catch. Kinds: ``silent`` (its status frames stop; it still obeys commands), ``encoder_jump``
    (the encoder reads 1e6 counts off), ``omega_inf`` (omega reads infinite), ``encoder_frozen`` (encoder
    and omega stop changing while the motor turns), ``stalled`` (the motor cannot turn; the encoder is
    honest). Records what the board did meanwhile: its largest |duty| from 0.5 s after the start on, and
    its spring's range."""

    muscle: int
    kind: str
    start_s: float
    duration_s: float
    max_duty_after_half_s: float = 0.0
    driven_until_s: float = 0.0  # the last time into the fault at which the board still had a duty != 0
    driven_hard_s: float = 0.0  # time in the fault at |duty| >= 10 % of full scale (the host's stall_duty)
    spring_m: list[float] = field(default_factory=lambda: [np.inf, -np.inf])
    _frozen: tuple[float, float] | None = None

    KINDS = ("silent", "encoder_jump", "omega_inf", "encoder_frozen", "stalled")

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s

    def report(self) -> dict:
        seen = self.spring_m[0] <= self.spring_m[1]
        return {"max_duty_after_0_5_s": round(self.max_duty_after_half_s, 1),
                "driven_until_s": round(self.driven_until_s, 3), "driven_hard_s": round(self.driven_hard_s, 3),
                "spring_mm": [round(1000 * float(v), 2) for v in self.spring_m] if seen else None}


def _sign(x: float) -> int:
    """numpy's sign for a float: -1, 0 or +1."""
    return (x > 0) - (x < 0)


def motor_tick(m: "DCMotorOptions", omega: float, duty: float, load_nm: float) -> tuple[float, float]:
    """One millisecond of one motor: its new speed (rad/s at the motor shaft) and its current (A), for a
    duty in the board's units and the tendon's torque on the shaft (``load_nm``, in the motor's turning
    sense). The gearbox passes the load with ``gear_efficiency`` either way: a motor paid out by its
    tendon feels load x efficiency, one winding against it load / efficiency; at rest it moves only when
    one of the two, with the motor's own torque, beats Coulomb friction, so a duty window, not a point,
    holds a tendon still. Friction stops a motor within a tick, never reverses it. Explicit Euler at
    1 ms, in Python floats; with efficiency 1 the very operations of the emulator before it had one."""
    kt, eta, friction = m.torque_constant_nm_a, m.gear_efficiency, m.friction_nm
    current = min(max((m.supply_v * duty / DUTY_MAX - kt * omega) / m.resistance_ohm, -m.current_limit_a),
                  m.current_limit_a)
    if abs(omega) > 1e-3:
        felt = load_nm * eta if (omega > 0) == (load_nm > 0) else load_nm / eta
        torque = kt * current + felt - m.viscous_nm_s * omega
        new = omega + (torque - friction * _sign(omega)) / m.inertia_kg_m2 * TICK_S
        return (0.0 if _sign(new) != _sign(omega) else new), current
    torque = kt * current + load_nm * eta - m.viscous_nm_s * omega  # moving the load's way
    if abs(torque) <= friction or _sign(torque) != _sign(load_nm):
        torque = kt * current + load_nm / eta - m.viscous_nm_s * omega  # against it
        if abs(torque) <= friction or _sign(torque) == _sign(load_nm):
            return 0.0, current
    return omega + (torque - friction * _sign(torque)) / m.inertia_kg_m2 * TICK_S, current


class DCMotorOptions(ConfigModel):
    """A small brushed DC motor with a planetary gearbox (Myorobotics-like numbers)."""

    supply_v: float = Field(default=24.0, gt=0, le=60, description="motor supply voltage (duty 4000 applies all of it)")
    resistance_ohm: float = Field(default=2.0, gt=0, le=100, description="winding resistance")
    torque_constant_nm_a: float = Field(default=0.0135, gt=0, le=1, description="also the back-EMF constant, V s/rad "
                                        "(with 24 V, 53:1 and a 6 mm winch: 0.2 m/s of tendon at no load)")
    inertia_kg_m2: float = Field(default=2e-6, gt=0, le=1e-2, description="rotor and gearbox, at the motor")
    friction_nm: float = Field(default=0.004, ge=0, le=1, description="Coulomb friction at the motor (holds the "
                               "tendon at pretension with duty 0)")
    viscous_nm_s: float = Field(default=1e-5, ge=0, le=1e-2, description="viscous friction at the motor shaft, N m s/rad")
    current_limit_a: float = Field(default=4.0, gt=0, le=50, description="the driver's current limit")
    gear_efficiency: float = Field(default=1.0, gt=0, le=1, description="the gearbox's efficiency, both ways: "
                                   "winding against a tension the motor supplies it / efficiency, paid out by it "
                                   "the motor feels it x efficiency (the MyoMuscle's: 0.59)")
    spindle_radius_m: float | None = Field(default=None, gt=0.001, le=0.05, description="the emulated units' real "
                                           "spindle, where it differs from what the host assumes; none: the host's "
                                           "motor_board.winch_radius_m")
    status_period_s: float = Field(default=0.01, ge=0.001, le=0.1, description="how often the boards report")
    # How the boards' sensors may count, against what the host assumes (its motor_board.direction): what
    # a first power-on can meet and the host side must survive (the API leaves signs and zeros open).
    duty_sign: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where "
                                                 "the motor's leads are swapped: a positive duty turns it (and its "
                                                 "encoder) the other way, so it shortens the tendon")
    encoder_sign: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where "
                                                    "the board's encoder (and omega) counts down while the motor "
                                                    "lengthens the tendon (its A/B channels swapped)")
    spring_sign: dict[str, Literal[1, -1]] = Field(default_factory=dict, description="per muscle name: -1 where "
                                                   "the spring's incremental encoder counts down as it stretches")
    spring_offset_ticks: dict[str, int] = Field(default_factory=dict, description="per muscle name: the spring "
                                                "count at no stretch (its zero where the board powered up)")
    status_dlc: int = Field(default=8, ge=0, le=8, description="the status frames' length (the API's host reads "
                            "any; myod expects 8)")


class MotorBoardEmulator:
    def __init__(self, arm: VirtualArm, bus: can.BusABC | list[can.BusABC], protocol: Protocol, order: np.ndarray,
                 home_m: np.ndarray, mechanics: Mechanics, motor: DCMotorOptions, winch_radius_m: float,
                 gear_ratio: float, bus_of: list[int] | None = None, names: list[str] | None = None) -> None:
        """``order[k]``: the arm's muscle index of config muscle k; ``home_m``: the encoder zeros (arm order);
        ``bus_of[k]``: which of the buses config muscle k's board is on."""
        self.buses = bus if isinstance(bus, list) else [bus]
        self.bus = self.buses[0]
        self.arm, self.protocol, self.motor = arm, protocol, motor
        self._bus_of = list(bus_of) if bus_of is not None else [0] * len(order)
        self.order = np.asarray(order)
        self.home_m = np.asarray(home_m, dtype=float)[self.order]  # config order from here on
        self.mechanics = mechanics
        self._m_per_rad = winch_radius_m / gear_ratio  # tendon metres per motor radian
        n = len(self.order)
        self.duty = np.zeros(n)
        # The emulated units all wind the same way (a positive motor angle lengthens the tendon), whatever
        # the host's motor_board.direction assumes: a wrong assumption must show, not follow.
        self.theta = (arm.data.act[self.order] - self.home_m) / self._m_per_rad
        self.omega = np.zeros(n)
        self.current = np.zeros(n)
        self._next_status = 0.0
        self.stalled: set[int] = set()  # config indices of motors that do not turn (tests)
        self.unplugged: set[int] = set()  # ... and of boards that send nothing
        self.injected: list[InjectedFault] = []  # myod sim --fault
        self.first_command_at = np.inf  # arm time of the host's first command: the faults' clock starts there
        self.commands_received = 0
        self.duty_changed_at = np.zeros(n)  # arm time of each motor's latest duty change
        self._last_command_at = np.full(n, np.nan)
        self.max_command_gap_s = np.zeros(n)  # longest silence between two command frames, per motor
        self._springs: deque[tuple[float, float]] = deque()  # (time, least spring of a connected tendon)
        self._connected = arm.connected[self.order]
        names = names or [str(k) for k in range(n)]
        self._duty_sign = [float(motor.duty_sign.get(name, 1)) for name in names]
        self._encoder_sign = np.array([float(motor.encoder_sign.get(name, 1)) for name in names])
        self._spring_sign = np.array([float(motor.spring_sign.get(name, 1)) for name in names])
        self._spring_offset = np.array([float(motor.spring_offset_ticks.get(name, 0)) for name in names])
        # Per motor in config order: its arm index, encoder zero and the sign of its leads.
        self._motors = list(zip(self.order.tolist(), self.home_m.tolist(), self._duty_sign))

    # -- frames in ---------------------------------------------------------------------------------
    def process(self) -> None:
        for bus in self.buses:
            self._process(bus)

    def _process(self, bus: can.BusABC) -> None:
        while True:
            msg = bus.recv(timeout=0)
            if msg is None:
                return
            try:
                frame = self.protocol.decode(msg)
            except FrameError:
                continue  # not for these boards
            if frame.kind == "MotorCommand" and frame.node not in self.unplugged:
                duty = float(np.clip(frame.signals["DutyCycle"], -DUTY_MAX, DUTY_MAX))
                if duty != self.duty[frame.node]:
                    self.duty_changed_at[frame.node] = self.arm.time
                self.duty[frame.node] = duty
                self.commands_received += 1
                self.first_command_at = min(self.first_command_at, self.arm.time)
                k, now = frame.node, self.arm.time
                if self._last_command_at[k] == self._last_command_at[k]:  # not NaN: a gap to measure
                    self.max_command_gap_s[k] = max(self.max_command_gap_s[k], now - self._last_command_at[k])
                self._last_command_at[k] = now

    # -- physics -----------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Frames in, then the motors and the arm in 1 ms ticks, reporting at the status period."""
        self.process()
        for _ in range(max(1, round(duration_s / TICK_S))):
            self._tick()
            if self.arm.time >= self._next_status - 1e-9:
                self._next_status = max(self._next_status + self.motor.status_period_s,
                                        self.arm.time + 0.5 * self.motor.status_period_s)
                self.publish_status()

    def _tick(self) -> None:
        """One millisecond of every motor, then of the arm. Per motor in Python floats: on 11 motors
        numpy's cost per call, not the arithmetic, was the time (3x slower)."""
        m, m_per_rad = self.motor, self._m_per_rad
        tensions = self.arm.tendon_tension().tolist()
        stuck = self.stalled | self._active("stalled") if (self.stalled or self.injected) else ()
        omegas, thetas, currents, wanted = self.omega.tolist(), self.theta.tolist(), [], []
        for k, ((arm_k, home, leads), duty) in enumerate(zip(self._motors, self.duty.tolist())):
            # The tension pulls the tendon longer: on the motor that is a torque in the lengthening direction.
            new, current = motor_tick(m, omegas[k], leads * duty, tensions[arm_k] * m_per_rad)
            if k in stuck:
                new = 0.0
            omegas[k] = new
            thetas[k] += new * TICK_S
            currents.append(leads * current)
            wanted.append(home + thetas[k] * m_per_rad)
        placed = self.arm.drive_motors(self._to_arm(np.array(wanted)))[self.order].tolist()
        for k, (got, want) in enumerate(zip(placed, wanted)):
            if abs(got - want) > 1e-12:  # the motor range's end stop
                thetas[k], omegas[k] = (got - self._motors[k][1]) / m_per_rad, 0.0
        self.theta, self.omega, self.current = np.array(thetas), np.array(omegas), np.array(currents)
        self.arm.advance(TICK_S)

    def _to_arm(self, config_order: np.ndarray) -> np.ndarray:
        out = np.empty_like(config_order)
        out[self.order] = config_order
        return out

    def _active(self, kind: str) -> set[int]:
        run_time = self.arm.time - self.first_command_at
        return {f.muscle for f in self.injected if f.kind == kind and f.active(run_time)}

    # -- frames out --------------------------------------------------------------------------------
    def publish_status(self) -> None:
        raw = self.arm.read()
        spring_m = raw.spring_deflection_m[self.order]
        now = self.arm.time
        self._springs.append((now, float(spring_m[self._connected].min())))
        while self._springs and self._springs[0][0] < now - 10.0:
            self._springs.popleft()
        # Motor turns and spring stretch as these boards' encoders count them.
        counts = np.rint(self.theta * self._m_per_rad / self.mechanics.m_per_count) * self._encoder_sign
        counts_per_ms = self.omega * self._m_per_rad / self.mechanics.m_per_count / 1000.0 * self._encoder_sign
        ticks = np.clip(np.rint(self._spring_sign * spring_m / self.mechanics.spring_m_per_tick + self._spring_offset),
                        -32768, 32767)
        milliamps = np.clip(np.rint(self.current * 1000.0), -32768, 32767)
        silent = self._inject(counts, counts_per_ms, spring_m)
        frames: list[list[can.Message]] = [[] for _ in self.buses]
        for k in range(len(self.order)):
            if k in self.unplugged or k in silent:
                continue
            frames[self._bus_of[k]] += [
                self.protocol.encode("MotorStatus", k, checked=False, Omega=float(counts_per_ms[k]),
                                     Position=int(counts[k])),
                self.protocol.encode("MotorAux", k, checked=False, Current=int(milliamps[k]), Spring=int(ticks[k]),
                                     Unused1=0, Unused2=0)]
        for bus, msgs in zip(self.buses, frames):
            self._transmit(bus, msgs)

    def _inject(self, counts: np.ndarray, counts_per_ms: np.ndarray, spring_m: np.ndarray) -> set[int]:
        """The injected faults' effect on this status (in place); the silent motors. Records each
        fault's duty and spring."""
        now, silent = self.arm.time - self.first_command_at, set()
        for fault in self.injected:
            k = fault.muscle
            if not fault.active(now):
                fault._frozen = None
                continue
            fault.spring_m = [min(fault.spring_m[0], spring_m[k]), max(fault.spring_m[1], spring_m[k])]
            if now >= fault.start_s + 0.5:
                fault.max_duty_after_half_s = max(fault.max_duty_after_half_s, abs(float(self.duty[k])))
            if self.duty[k] != 0.0:
                fault.driven_until_s = now - fault.start_s
            if abs(self.duty[k]) >= 0.1 * DUTY_MAX:
                fault.driven_hard_s += self.motor.status_period_s
            if fault.kind == "silent":
                silent.add(k)
            elif fault.kind == "encoder_jump":
                counts[k] += ENCODER_JUMP_COUNTS
            elif fault.kind == "omega_inf":
                counts_per_ms[k] = np.inf
            elif fault.kind == "encoder_frozen":
                fault._frozen = fault._frozen or (float(counts[k]), float(counts_per_ms[k]))
                counts[k], counts_per_ms[k] = fault._frozen
        return silent

    def _transmit(self, bus: can.BusABC, msgs: list[can.Message]) -> None:
        """A tick's frames on one bus: together where the bus takes them so (``myod sim``'s server)."""
        if self.motor.status_dlc != 8:  # a board sending shorter status frames
            for msg in msgs:
                msg.data, msg.dlc = bytes(msg.data)[:self.motor.status_dlc], self.motor.status_dlc
        try:
            if hasattr(bus, "send_many"):
                bus.send_many(msgs)
            else:
                for msg in msgs:
                    bus.send(msg)
        except can.CanError as exc:
            log.debug("motor board frame not sent: %s", exc)

    def summary(self) -> dict:
        """What the boards saw: last duties, the longest silence between commands (one still going at the
        end counts too), and the least spring elongation of a connected tendon over the last 10 s."""
        now = self.arm.time
        silent = np.where(np.isnan(self._last_command_at), now, now - self._last_command_at)
        return {"duties": [round(float(d), 1) for d in self.duty],
                "max_command_gap_ms": round(1000 * float(np.maximum(self.max_command_gap_s, silent).max()), 1),
                "min_spring_mm_last_10s": round(1000 * min((s for _, s in self._springs), default=0.0), 2),
                "commands_received": self.commands_received}

    def tendon_speed_limit_m_s(self) -> float:
        """No-load tendon speed at full duty (for docs and tests)."""
        return self.motor.supply_v / self.motor.torque_constant_nm_a * self._m_per_rad

