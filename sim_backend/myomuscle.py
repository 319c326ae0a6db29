"""The Myorobotics muscle unit (MyoMuscle) from its public design data: the parts the virtual arm's
muscles are to be built from (docs/virtual-arm.md, "The MyoMuscle", gives each number's source).

A MyoMuscle is a brushless DC motor with a 53:1 gearbox that winds the tendon on a spindle. Before it
leaves the unit the tendon runs around two pulleys on a series-elastic element: its tension compresses a
linear spring (Gutekunst D-311), and the pulleys' geometry turns the spring's linear force into a
progressive one in the tendon's elongation. A magnetic strip on the spring's guide shaft counts the
compression (15 um per count); the motor's encoder counts 2048 per motor turn; the board measures the
winding current.

Two pieces, each with one job: ``SpringUnit`` (tendon elongation <-> spring compression <-> tension) and
``MotorUnits`` (the motors of n muscles, vectorised: duty and tendon tension in, motor angle and current
out, the gearbox's efficiency both ways). ``sensor_counts`` gives what a board reports, in its own units.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from pydantic import Field

from myod.config import ConfigModel

SPRING_M_PER_COUNT = 2.4e-3 / (40 * 4)  # the strip's 2.4 mm pole pair, 40 pulses each, read 4x: 15 um


class SpringOptions(ConfigModel):
    """The series-elastic element: a compression spring behind two deflection pulleys. The lengths are
    the unit's geometry as the CARDSflow muscle model gives it (c1..c4, two straight tendon pieces)."""

    stiffness_n_m: float = Field(default=30682.0, gt=0, le=1e6, description="the spring's rate (D-311: 30.682 N/mm)")
    max_force_n: float = Field(default=664.58, gt=0, le=1e4, description="the spring's force at its longest "
                               "travel (D-311: 664.58 N); beyond it the spring is blocked")
    c1_m: float = Field(default=0.012, gt=0, le=0.1, description="offset of the first pulley from the spring axis")
    c2_m: float = Field(default=0.008, gt=0, le=0.1, description="offset of the second pulley from the spring axis")
    c3_m: float = Field(default=0.018, gt=0, le=0.1, description="axial distance between the two pulleys")
    c4_m: float = Field(default=0.039, gt=0, le=0.2, description="axial length of the first tendon piece at rest")
    blocked_stiffness_n_m: float = Field(default=1e6, gt=0, le=1e8, description="the tendon's own stiffness once "
                                         "the spring is blocked (Dyneema: assumed, far stiffer than the spring)")


class SpringUnit:
    """Tendon elongation (how much longer the tendon is than with the spring relaxed) to spring
    compression and tension. Compressing the spring by dx shortens the tendon's path inside the unit by
    (cos a1 + cos a2) dx, about 1.95 dx, so the tension is k dx / (cos a1 + cos a2): 15.8 N per mm of
    compression at first, stiffer as the angles grow (progressive)."""

    TABLE_POINTS = 2001

    def __init__(self, options: SpringOptions | None = None) -> None:
        self.options = options or SpringOptions()
        o = self.options
        self.max_compression_m = o.max_force_n / o.stiffness_n_m
        if self.max_compression_m >= o.c4_m:
            raise ValueError(f"the spring's travel ({1000 * self.max_compression_m:.1f} mm at max_force_n) must be "
                             f"shorter than c4_m ({1000 * o.c4_m:.1f} mm): the pulleys would pass each other")

    def path_m(self, compression_m: np.ndarray | float) -> np.ndarray:
        """The tendon's path length inside the unit (the pieces that change with the compression)."""
        o, dx = self.options, np.asarray(compression_m, dtype=float)
        return np.hypot(o.c1_m, o.c4_m - dx) + np.hypot(o.c2_m, o.c3_m + o.c4_m - dx)

    def path_ratio(self, compression_m: np.ndarray | float) -> np.ndarray:
        """-d(path)/d(compression) = cos a1 + cos a2: tendon metres released per metre of compression."""
        o, dx = self.options, np.asarray(compression_m, dtype=float)
        return ((o.c4_m - dx) / np.hypot(o.c1_m, o.c4_m - dx)
                + (o.c3_m + o.c4_m - dx) / np.hypot(o.c2_m, o.c3_m + o.c4_m - dx))

    def elongation_m(self, compression_m: np.ndarray | float) -> np.ndarray:
        return self.path_m(0.0) - self.path_m(compression_m)

    @cached_property
    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        compression = np.linspace(0.0, self.max_compression_m, self.TABLE_POINTS)
        return self.elongation_m(compression), compression

    @property
    def max_elongation_m(self) -> float:
        """The tendon elongation at which the spring is blocked."""
        return float(self._table[0][-1])

    def compression_m(self, elongation_m: np.ndarray | float) -> np.ndarray:
        """The spring's compression for a tendon elongation: 0 when slack, its travel once blocked."""
        elongation, compression = self._table
        return np.interp(elongation_m, elongation, compression, left=0.0, right=self.max_compression_m)

    def tension_n(self, elongation_m: np.ndarray | float) -> np.ndarray:
        """The tendon's tension: 0 when slack (a tendon only pulls); beyond the blocked spring the
        tendon itself stretches."""
        e = np.asarray(elongation_m, dtype=float)
        dx = self.compression_m(e)
        spring = self.options.stiffness_n_m * dx / self.path_ratio(dx)
        beyond = np.maximum(0.0, e - self.max_elongation_m)
        return spring + self.options.blocked_stiffness_n_m * beyond

    @cached_property
    def _tangent_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tension and stiffness on a grid of elongations to 2 mm past the blocked spring."""
        elongation = np.linspace(0.0, self.max_elongation_m, self.TABLE_POINTS)
        return elongation, self.tension_n(elongation), self.stiffness_n_m(elongation)

    def tangent(self, elongation_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tension and stiffness at each elongation (>= 0), interpolated in a table: what the arm asks for
        at every step, at two ``np.interp`` calls instead of a dozen array operations. Beyond the blocked
        spring the tendon's own stiffness."""
        grid, tension, stiffness = self._tangent_table
        beyond = np.maximum(0.0, elongation_m - self.max_elongation_m)
        return (np.interp(elongation_m, grid, tension) + self.options.blocked_stiffness_n_m * beyond,
                np.interp(elongation_m, grid, stiffness, right=self.options.blocked_stiffness_n_m))

    def stiffness_n_m(self, elongation_m: np.ndarray | float) -> np.ndarray:
        """d(tension)/d(elongation), for the tendon at that elongation (numerically, 1 um)."""
        e = np.asarray(elongation_m, dtype=float)
        return (self.tension_n(e + 5e-7) - self.tension_n(np.maximum(0.0, e - 5e-7))) / (
            e + 5e-7 - np.maximum(0.0, e - 5e-7))


class MotorOptions(ConfigModel):
    """The muscle's motor, gearbox and spindle. Electrical and inertial figures are the Roboy muscle
    simulation's for this motor family; ratio, encoder and supply from the Myorobotics documentation."""

    supply_v: float = Field(default=24.0, gt=0, le=60, description="the board's supply; duty 4000 applies all of it")
    resistance_ohm: float = Field(default=0.797, gt=0, le=100, description="terminal resistance")
    torque_constant_nm_a: float = Field(default=0.0142, gt=0, le=1, description="torque constant, also the back-EMF "
                                        "constant in V s/rad")
    inertia_kg_m2: float = Field(default=4.49e-7, gt=0, le=1e-2, description="rotor (4.09 g cm2) and gearbox "
                                 "(0.4 g cm2), at the motor shaft")
    current_limit_a: float = Field(default=8.0, gt=0, le=50, description="the driver's current limit (assumed: "
                                   "not public; the board's sensor reads to about 16.5 A)")
    gear_ratio: float = Field(default=53.0, gt=0, le=1000, description="motor turns per spindle turn")
    gear_efficiency: float = Field(default=0.59, gt=0, le=1, description="the gearbox's efficiency, driving; "
                                   "back-driven the load loses the same share")
    friction_nm: float = Field(default=0.0, ge=0, le=1, description="Coulomb friction at the motor shaft "
                               "(assumed: none measured is public)")
    spindle_radius_m: float = Field(default=0.0045, gt=0, le=0.05, description="radius the tendon winds on "
                                    "(4.5 mm; Roboy models also use 5 and 5.5 mm)")
    encoder_counts_per_rev: int = Field(default=2048, gt=0, le=1 << 20, description="motor encoder counts per "
                                        "motor turn (512 lines, read 4x)")


class MotorUnits:
    """The motors of n muscles, integrated in fixed steps. Positive angle and speed pay the tendon out.

    The gearbox passes power with ``gear_efficiency`` either way: winding against a tension T the motor
    must supply T r / (N eta); paid out by it, it feels only T r eta / N. At rest it stays put while its
    own torque lies between those two, so a tendon under tension is held partly by the gearbox itself.
    The winding is integrated implicitly in its back-EMF: at these figures its mechanical time constant
    is 1.8 ms, too close to a 1 ms step for an explicit one."""

    def __init__(self, n: int, options: MotorOptions | None = None) -> None:
        self.options = options or MotorOptions()
        self.angle_rad = np.zeros(n)  # motor shaft, from its zero
        self.speed_rad_s = np.zeros(n)
        self.current_a = np.zeros(n)

    @property
    def m_per_rad(self) -> float:
        """Tendon metres per motor radian."""
        return self.options.spindle_radius_m / self.options.gear_ratio

    @property
    def position_m(self) -> np.ndarray:
        """Tendon paid out from the motor's zero (m; + is longer)."""
        return self.angle_rad * self.m_per_rad

    def no_load_speed_rad_s(self) -> float:
        """The spindle's speed at full duty with no tendon: supply over the back-EMF constant, geared."""
        return self.options.supply_v / self.options.torque_constant_nm_a / self.options.gear_ratio

    def step(self, duty: np.ndarray, tension_n: np.ndarray, dt_s: float,
             stalled: np.ndarray | None = None) -> None:
        """One step: ``duty`` in [-1, 1] (the board's -4000..4000 over 4000; + pays out), each tendon's
        tension. ``stalled``: motors that cannot turn (a blocked gearbox)."""
        o, kt = self.options, self.options.torque_constant_nm_a
        volts = o.supply_v * np.clip(duty, -1.0, 1.0)
        load = np.asarray(tension_n, dtype=float) * self.m_per_rad  # at the motor shaft, towards paying out
        eta, f = o.gear_efficiency, o.friction_nm
        # Which side drives decides the gearbox's loss: paid out by the load, or winding against it. At
        # rest the motor moves only if its torque (at zero speed) and the load beat the gearbox and friction.
        standstill_torque = np.clip(kt * volts / o.resistance_ohm, -kt * o.current_limit_a, kt * o.current_limit_a)
        out = self.speed_rad_s > 1e-9
        winding = self.speed_rad_s < -1e-9
        rest = ~(out | winding)
        out = out | (rest & (standstill_torque + load * eta > f))
        winding = winding | (rest & ~out & (standstill_torque + load / eta < -f))
        load_felt = np.where(out, load * eta, load / eta) + np.where(out, -f, f)
        h = dt_s / o.inertia_kg_m2
        speed = (self.speed_rad_s + h * (kt * volts / o.resistance_ohm + load_felt)) / (
            1.0 + h * kt * kt / o.resistance_ohm)  # implicit in the back-EMF's damping
        current = (volts - kt * speed) / o.resistance_ohm
        limited = np.abs(current) > o.current_limit_a
        if limited.any():  # the driver holds the current at its limit: no back-EMF damping then
            held = np.clip(current, -o.current_limit_a, o.current_limit_a)
            speed = np.where(limited, self.speed_rad_s + h * (kt * held + load_felt), speed)
        # Friction and the gearbox can stop a motor within a step, never reverse it.
        speed = np.where(out, np.maximum(speed, 0.0), np.where(winding, np.minimum(speed, 0.0), 0.0))
        if stalled is not None:
            speed = np.where(stalled, 0.0, speed)
        self.current_a = np.clip((volts - kt * speed) / o.resistance_ohm, -o.current_limit_a, o.current_limit_a)
        self.angle_rad = self.angle_rad + speed * dt_s
        self.speed_rad_s = speed


def sensor_counts(motors: MotorUnits, compression_m: np.ndarray) -> dict[str, np.ndarray]:
    """What a motor board reports, in its own units: encoder counts and counts per ms (motor shaft),
    spring counts (15 um), current in mA."""
    per_rad = motors.options.encoder_counts_per_rev / (2 * math.pi)
    return {"encoder": np.rint(motors.angle_rad * per_rad),
            "counts_per_ms": motors.speed_rad_s * per_rad / 1000.0,
            "spring": np.rint(np.asarray(compression_m) / SPRING_M_PER_COUNT),
            "current_ma": np.rint(motors.current_a * 1000.0)}
