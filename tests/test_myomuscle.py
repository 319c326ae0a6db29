"""The MyoMuscle model against answers from outside it: the Myorobotics calibration fit of the D-311 spring,
the measured no-load speed, the encoder and strip resolutions, and the gearbox's efficiency both ways
(the emulated motor boards' DC motor, ``motor_tick``, with the MyoMuscle's figures)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_backend.motorboards import DCMotorOptions, motor_tick
from sim_backend.myomuscle import D311_FORCE_POLY, MECHANICS, MOTOR, SPRING_M_PER_COUNT, SpringOptions, SpringUnit

# The Myorobotics host's fit for the D-311 spring: tendon force (N) against strip counts, f = a d + b d^2
# (Roboy/flexrayusbinterface, FlexRayHardwareInterface.cpp, spring type "Soft", "D311-spring").
D311_FIT = tuple(D311_FORCE_POLY[1:])
RATIO, SPINDLE_M = MECHANICS["gear_ratio"], MECHANICS["winch_radius_m"]


def test_the_spring_geometry_gives_the_published_force_per_count():
    """Nothing in the model was fitted to it: the catalogue rate (30.682 N/mm), the pulley geometry and
    the strip's 15 um per count give the calibration fit's slope within 1 %."""
    spring = SpringUnit()
    counts = np.arange(1, 60)  # the first 0.9 mm: where the fit's quadratic term is below 0.1 N
    compression = counts * SPRING_M_PER_COUNT
    tension = spring.tension_n(spring.elongation_m(compression))
    fit = D311_FIT[0] * counts + D311_FIT[1] * counts ** 2
    assert np.allclose(tension, fit, rtol=0.01)
    assert SPRING_M_PER_COUNT == pytest.approx(15e-6)


def test_the_spring_is_progressive_pulls_only_and_blocks_at_its_travel():
    spring = SpringUnit()
    assert spring.tension_n(0.0) == 0.0 and spring.tension_n(-0.005) == 0.0  # slack: no push
    elongation = np.linspace(0.0005, spring.max_elongation_m - 0.0005, 50)
    assert np.all(np.diff(spring.stiffness_n_m(elongation)) > 0)  # stiffer as it compresses
    assert 8000 < spring.stiffness_n_m(0.001) < 8300  # 30682 / 1.95^2 at first
    # the round trip: compression -> elongation -> compression
    compression = np.linspace(0.0, spring.max_compression_m, 7)
    assert np.allclose(spring.compression_m(spring.elongation_m(compression)), compression, atol=1e-7)
    # the elongation is the path ratio integrated: 41.1 mm of tendon over the spring's 21.7 mm of travel
    travel = np.linspace(0.0, spring.max_compression_m, 20001)
    ratio = spring.path_ratio(travel)
    integral = float(np.sum((ratio[1:] + ratio[:-1]) / 2 * np.diff(travel)))
    assert spring.max_elongation_m == pytest.approx(integral, rel=1e-6)
    assert spring.max_elongation_m == pytest.approx(0.0411, abs=1e-4)
    # blocked at the catalogue's 664.58 N on the spring: the tendon then stretches at its own stiffness
    top = spring.tension_n(spring.max_elongation_m)
    assert top == pytest.approx(664.58 / spring.path_ratio(spring.max_compression_m), rel=1e-6)
    assert spring.tension_n(spring.max_elongation_m + 0.001) == pytest.approx(top + 1000.0, rel=1e-3)


def test_a_spring_whose_travel_would_pass_the_pulleys_is_refused():
    with pytest.raises(ValueError, match="max_force_n.*c4_m"):
        SpringUnit(SpringOptions(max_force_n=2000.0))


class Motor:
    """One emulated MyoMuscle motor (``motor_tick``) stepped in 1 ms ticks; + turns pay the tendon out."""

    def __init__(self, **changes) -> None:
        self.options = DCMotorOptions(**{**MOTOR, **changes})
        self.speed_rad_s, self.angle_rad, self.current_a = 0.0, 0.0, 0.0

    def run(self, duty_fraction: float, tension_n: float, seconds: float) -> None:
        load = tension_n * SPINDLE_M / RATIO  # at the motor shaft, towards paying out
        for _ in range(round(seconds / 0.001)):
            self.speed_rad_s, self.current_a = motor_tick(self.options, self.speed_rad_s, 4000.0 * duty_fraction,
                                                          load)
            self.angle_rad += self.speed_rad_s * 0.001


def test_full_duty_with_no_tendon_reaches_the_measured_no_load_speed():
    """Supply over the back-EMF constant, geared 53:1: 31.9 rad/s at the spindle; the Myorobotics tests
    measured about 35 rad/s at 100 % duty with no tendon. Both ways alike, and the current falls to 0."""
    for duty, sign in ((1.0, 1), (-1.0, -1)):
        motor = Motor()
        motor.run(duty, 0.0, 0.5)
        assert motor.speed_rad_s / RATIO == pytest.approx(sign * 31.9, abs=0.1)
        assert abs(motor.current_a) < 1e-6
    assert abs(31.9 - 35.0) / 35.0 < 0.10


def test_the_gearbox_is_harder_to_back_drive_than_to_drive():
    """At duty 0 a tension creeps the tendon out through the shorted winding, slowed by the gearbox's
    loss; winding the same tension in at the same slow speed takes 1/eta^2 (2.9x) the motor torque."""
    o, tension = DCMotorOptions(**MOTOR), 100.0
    creeping = Motor()
    creeping.run(0.0, tension, 0.5)
    load = tension * SPINDLE_M / RATIO
    damping = o.torque_constant_nm_a ** 2 / o.resistance_ohm
    assert creeping.speed_rad_s == pytest.approx(load * o.gear_efficiency / damping, rel=0.01)
    assert creeping.speed_rad_s * SPINDLE_M / RATIO == pytest.approx(0.0017, abs=0.0001)  # 1.7 mm/s at 100 N
    # The duty that holds it still is a window, not a point: between the back-driven and the driving load.
    duty_per_nm = o.resistance_ohm / (o.torque_constant_nm_a * o.supply_v)
    weakest, strongest = -load * o.gear_efficiency * duty_per_nm, -load / o.gear_efficiency * duty_per_nm
    for duty, moves in ((0.9 * weakest, "out"), (weakest * 1.1, None), (strongest * 0.9, None),
                        (strongest * 1.1, "in")):
        motor = Motor()
        motor.run(duty, tension, 0.2)
        seen = "out" if motor.speed_rad_s > 0 else "in" if motor.speed_rad_s < 0 else None
        assert seen == moves, (duty, motor.speed_rad_s)
    assert strongest / weakest == pytest.approx(1 / o.gear_efficiency ** 2)


def test_friction_stops_a_motor_and_never_reverses_it():
    motor = Motor(friction_nm=0.002)
    motor.run(0.5, 0.0, 0.2)
    assert motor.speed_rad_s > 100
    motor.run(0.0, 0.0, 0.3)  # the shorted winding and friction brake it
    stopped_at = motor.angle_rad
    motor.run(0.0, 0.0, 0.1)
    assert motor.speed_rad_s == 0.0 and motor.angle_rad == stopped_at


def test_at_its_current_limit_the_motor_holds_what_the_gearbox_helps_it_hold():
    """Winding in at full duty against a tension it cannot beat, the driver limits the current; the
    gearbox's loss holds the rest: the tendon pays out only beyond I_max Kt N / (r eta), 2268 N here."""
    o = DCMotorOptions(**MOTOR)
    beaten_at = o.current_limit_a * o.torque_constant_nm_a * RATIO / (SPINDLE_M * o.gear_efficiency)
    assert beaten_at == pytest.approx(2268, abs=1)
    for tension, pays_out in ((0.97 * beaten_at, False), (1.03 * beaten_at, True)):
        motor = Motor()
        motor.run(-1.0, tension, 0.1)
        assert motor.current_a == pytest.approx(-o.current_limit_a)
        assert (motor.speed_rad_s > 0) == pays_out, tension


def test_with_efficiency_one_the_motor_is_the_plain_dc_motor():
    """The emulator's default motor has no gearbox loss: one torque either way, as before it had one."""
    motor = Motor(gear_efficiency=1.0, friction_nm=0.0)
    motor.run(0.0, 100.0, 0.5)
    o = motor.options
    load = 100.0 * SPINDLE_M / RATIO
    assert motor.speed_rad_s == pytest.approx(load / (o.torque_constant_nm_a ** 2 / o.resistance_ohm), rel=0.01)
