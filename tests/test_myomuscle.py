"""The MyoMuscle model against answers from outside it: the Myorobotics calibration fit of the D-311 spring,
the measured no-load speed, the encoder and strip resolutions, and the gearbox's efficiency both ways."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_backend.myomuscle import (SPRING_M_PER_COUNT, MotorOptions, MotorUnits, SpringOptions, SpringUnit,
                                   sensor_counts)

# The Myorobotics host's fit for the D-311 spring: tendon force (N) against strip counts, f = a d + b d^2
# (Roboy/flexrayusbinterface, FlexRayHardwareInterface.cpp, spring type "Soft", "D311-spring").
D311_FIT = (0.237536, -0.000032)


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


def run(motors: MotorUnits, duty, tension, seconds: float) -> None:
    duty, tension = np.broadcast_to(duty, motors.angle_rad.shape), np.broadcast_to(tension, motors.angle_rad.shape)
    for _ in range(round(seconds / 0.001)):
        motors.step(duty, tension, 0.001)


def test_full_duty_with_no_tendon_reaches_the_measured_no_load_speed():
    """Supply over the back-EMF constant, geared 53:1: 31.9 rad/s at the spindle; the Myorobotics tests
    measured about 35 rad/s at 100 % duty with no tendon. Both ways alike, and the current falls to 0."""
    motors = MotorUnits(2)
    run(motors, [1.0, -1.0], 0.0, 0.5)
    spindle = motors.speed_rad_s / motors.options.gear_ratio
    assert spindle == pytest.approx([31.9, -31.9], abs=0.1)
    assert abs(spindle[0] - 35.0) / 35.0 < 0.10
    assert np.allclose(motors.current_a, 0.0, atol=1e-6)


def test_the_gearbox_is_harder_to_back_drive_than_to_drive():
    """At duty 0 a tension creeps the tendon out through the shorted winding, slowed by the gearbox's
    loss; winding the same tension in at the same slow speed takes 1/eta^2 (2.9x) the motor torque."""
    o, tension = MotorOptions(), 100.0
    creeping = MotorUnits(1)
    run(creeping, 0.0, tension, 0.5)
    load = tension * o.spindle_radius_m / o.gear_ratio
    damping = o.torque_constant_nm_a ** 2 / o.resistance_ohm
    assert creeping.speed_rad_s[0] == pytest.approx(load * o.gear_efficiency / damping, rel=1e-3)
    assert creeping.speed_rad_s[0] > 0  # out: the tension wins, slowly
    # The duty that holds it still is a window, not a point: between the back-driven and the driving load.
    duty_per_nm = o.resistance_ohm / (o.torque_constant_nm_a * o.supply_v)
    weakest, strongest = -load * o.gear_efficiency * duty_per_nm, -load / o.gear_efficiency * duty_per_nm
    for duty, moves in ((0.9 * weakest, "out"), (weakest * 1.1, None), (strongest * 0.9, None),
                        (strongest * 1.1, "in")):
        motor = MotorUnits(1)
        run(motor, duty, tension, 0.2)
        seen = "out" if motor.speed_rad_s[0] > 0 else "in" if motor.speed_rad_s[0] < 0 else None
        assert seen == moves, (duty, motor.speed_rad_s)
    assert strongest / weakest == pytest.approx(1 / o.gear_efficiency ** 2)


def test_friction_stops_a_motor_and_never_reverses_it():
    motors = MotorUnits(1, MotorOptions(friction_nm=0.002))
    run(motors, 0.5, 0.0, 0.2)
    assert motors.speed_rad_s[0] > 100
    run(motors, 0.0, 0.0, 0.3)  # the shorted winding and friction brake it
    stopped_at = motors.angle_rad.copy()
    run(motors, 0.0, 0.0, 0.1)
    assert motors.speed_rad_s[0] == 0.0 and np.array_equal(motors.angle_rad, stopped_at)


def test_at_its_current_limit_the_motor_holds_what_the_gearbox_helps_it_hold():
    """Winding in at full duty against a tension it cannot beat, the driver limits the current; the
    gearbox's loss holds the rest: the tendon pays out only beyond I_max Kt N / (r eta), 2268 N here."""
    o = MotorOptions()
    beaten_at = o.current_limit_a * o.torque_constant_nm_a * o.gear_ratio / (o.spindle_radius_m * o.gear_efficiency)
    assert beaten_at == pytest.approx(2268, abs=1)
    for tension, pays_out in ((0.97 * beaten_at, False), (1.03 * beaten_at, True)):
        motors = MotorUnits(1)
        run(motors, -1.0, tension, 0.1)
        assert motors.current_a[0] == pytest.approx(-o.current_limit_a)
        assert (motors.speed_rad_s[0] > 0) == pays_out, tension


def test_the_boards_readings_are_in_their_own_units():
    motors = MotorUnits(1)
    motors.angle_rad[:] = 2 * math.pi * 53  # one spindle turn
    counts = sensor_counts(motors, np.array([0.001]))
    assert counts["encoder"][0] == 512 * 4 * 53  # 108544 per spindle turn
    assert counts["spring"][0] == 67  # 66.7 counts per mm of compression
    assert motors.position_m[0] == pytest.approx(2 * math.pi * 0.0045)  # the tendon wound on a 4.5 mm spindle
