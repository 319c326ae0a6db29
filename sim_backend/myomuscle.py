"""The Myorobotics muscle unit (MyoMuscle) from its public design data: the parts the virtual arm's
muscles are to be built from (docs/virtual-arm.md, "The MyoMuscle", gives each number's source).

A MyoMuscle is a brushless DC motor with a 53:1 gearbox that winds the tendon on a spindle. Before it
leaves the unit the tendon runs around two pulleys on a series-elastic element: its tension compresses a
linear spring (Gutekunst D-311), and the pulleys' geometry turns the spring's linear force into a
progressive one in the tendon's elongation. A magnetic strip on the spring's guide shaft counts the
compression (15 um per count); the motor's encoder counts 2048 per motor turn; the board measures the
winding current.

``SpringUnit`` turns tendon elongation into spring compression and tension; ``MOTOR`` and ``MECHANICS``
are the motor, gearbox, spindle and sensors' figures for the emulated motor boards (their DC motor,
``sim_backend.motorboards.motor_tick``, has the gearbox's efficiency both ways).
"""

from __future__ import annotations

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


# The MyoMuscle's motor and gearbox, for the emulated motor boards' DC motors
# (``sim_backend.motorboards.DCMotorOptions``, ``backend.options.motors``): electrical and inertial
# figures are the Roboy muscle simulation's for this motor family; the supply and ratio are the
# Myorobotics documentation's; current limit and friction are not public (assumed).
MOTOR = {"supply_v": 24.0, "resistance_ohm": 0.797, "torque_constant_nm_a": 0.0142,
         "inertia_kg_m2": 4.49e-7,  # rotor 4.09 g cm2 and gearbox 0.4 g cm2, at the motor shaft
         "current_limit_a": 8.0, "gear_efficiency": 0.59, "friction_nm": 0.0, "viscous_nm_s": 0.0}
# ... and what the host's motor-board profile must know of it (``backend.options.motor_board``):
# 512 lines read 4x per motor turn, 53:1, a 4.5 mm spindle (Roboy's models also use 5 and 5.5 mm).
MECHANICS = {"counts_per_rev": 2048, "gear_ratio": 53.0, "winch_radius_m": 0.0045,
             "spring_m_per_tick": SPRING_M_PER_COUNT}
# The Myorobotics host's own calibration fit of the D-311: tendon force (N) from strip counts.
D311_FORCE_POLY = [0.0, 0.237536, -0.000032]
