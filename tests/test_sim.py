"""The virtual arm: anatomy, pull-only elastic tendons, motor dynamics, sensors, ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_config
from myod.backend import Command
from myod.registry import create_backend
from sim_backend.arm import VirtualArm

SHOULDER = ["shoulder_front", "shoulder_front_lat", "shoulder_lat", "shoulder_back_lat", "shoulder_back",
            "shoulder_back_med", "shoulder_med", "shoulder_front_med"]


@pytest.fixture(scope="module")
def neutral():
    """Neutral motor positions (15 mm pretension), computed once: settling takes a moment."""
    return VirtualArm().settle_neutral(0.015)


def arm_at(neutral, half_range=0.012, **kwargs) -> VirtualArm:
    arm = VirtualArm(**kwargs)
    arm.settle_neutral(0.015)
    arm.set_motor_range(neutral - half_range, neutral + half_range)
    arm.place_motors(neutral)
    return arm


def test_anatomy_eight_shoulder_two_elbow_one_across_both():
    arm = VirtualArm()
    assert len(arm.muscles) == 11 and arm.timestep == 0.001
    spans = dict(zip(arm.muscles, arm.joints_spanned()))
    assert [n for n, s in spans.items() if s == {"shoulder"}] == SHOULDER
    assert sorted(n for n, s in spans.items() if s == {"elbow"}) == ["biceps", "triceps"]
    assert [n for n, s in spans.items() if s == {"shoulder", "elbow"}] == ["biarticular"]


def test_tendons_only_pull_and_a_slack_tendon_exerts_no_force(neutral):
    arm = arm_at(neutral, half_range=0.05)
    release = neutral.copy()
    release[0] += 0.05  # far beyond its pretension: slack
    arm.command(release)
    arm.advance(1.0)
    force = arm.data.actuator_force
    assert np.all(force <= 0.0)
    assert force[0] == 0.0 and arm.spring_deflection()[0] == 0.0
    assert arm.read().spring_deflection_m[0] == 0.0


def test_disconnected_muscle_exerts_no_force_and_reads_no_tension(neutral):
    arm = arm_at(neutral, disconnected=["shoulder_lat"])
    arm.advance(0.5)
    i = arm.muscles.index("shoulder_lat")
    assert arm.data.actuator_force[i] == 0.0 and arm.read().spring_deflection_m[i] == 0.0
    assert arm.read().spring_deflection_m.sum() > 0.05  # the others still pull
    with pytest.raises(ValueError, match="unknown muscle"):
        VirtualArm(disconnected=["wing"])


def test_motor_has_lag_and_speed_limit(neutral):
    arm = arm_at(neutral)
    start = arm.read().motor_position_m[2]
    target = neutral.copy()
    target[2] -= 0.012
    arm.command(target)
    positions = []
    for _ in range(40):
        arm.advance(0.01)
        positions.append(arm.read().motor_position_m[2])
    moved = start - np.array(positions)
    speeds = np.diff(moved) / 0.01
    assert moved[0] < 0.003            # a 12 mm step is not there after 10 ms ...
    assert speeds.max() <= 0.2 + 1e-3  # ... the motor never exceeds its speed limit ...
    assert moved[-1] == pytest.approx(0.012, abs=2e-4)  # ... and arrives within 0.4 s


def test_motor_never_leaves_the_calibrated_range(neutral):
    arm = arm_at(neutral)
    arm.command(neutral + 1.0)
    arm.advance(1.0)
    assert np.all(arm.data.act <= neutral + 0.012 + 1e-9)


def test_sensors_are_quantised(neutral):
    arm = arm_at(neutral)
    arm.advance(0.3)
    raw = arm.read()
    for values, quantum in ((raw.motor_position_m, 1e-5), (raw.spring_deflection_m, 1e-4)):
        counts = values / quantum
        assert np.allclose(counts, np.round(counts), atol=1e-6)


def test_ground_truth_and_a_load_at_the_tip(neutral):
    plain = arm_at(neutral)
    weight = """<mujoco><worldbody><body name="weight" pos="0 0 -0.05">
      <inertial pos="0 0 0" mass="0.5" diaginertia="1e-4 1e-4 1e-4"/><geom type="sphere" size="0.04"/>
    </body></worldbody></mujoco>"""
    loaded = VirtualArm(tip_attachment=weight)
    loaded.set_motor_range(neutral - 0.012, neutral + 0.012)
    loaded.place_motors(neutral)
    for arm in (plain, loaded):
        arm.advance(2.0)
    truth = plain.ground_truth()
    assert truth.dislocations == 0 and not truth.dislocated
    assert truth.tip_position_m.shape == (3,) and truth.shoulder_displacement_m.shape == (3,)
    assert 0 <= truth.shoulder_elevation_deg < 60 and 0 <= truth.elbow_deg <= 140
    assert "tip/weight" in [loaded.model.body(i).name for i in range(loaded.model.nbody)]
    # The weight pulls harder on the tendons that hold the arm up.
    assert loaded.spring_deflection()[:8].sum() > plain.spring_deflection()[:8].sum() + 0.005


def test_the_shoulder_dislocates_when_every_tendon_is_slack(neutral):
    arm = arm_at(neutral, half_range=0.06)
    arm.command(neutral + 0.06)
    arm.advance(1.5)
    assert np.all(arm.spring_deflection()[:8] == 0.0)  # every shoulder tendon slack
    truth = arm.ground_truth()
    assert truth.shoulder_displacement_m[2] < -0.02  # the head dropped out of the socket
    assert truth.dislocated and truth.dislocations == 1


def test_sim_backend_normalises_and_maps_set_points(direct_data):
    config = make_config(direct_data)
    backend = create_backend(config)
    m = backend.read()
    assert np.allclose(m.x, 0.0, atol=0.02) and np.allclose(m.l, 0.0, atol=1e-3)  # neutral posture
    assert np.all(m.s >= -config.sensors.alpha) and np.all(m.s <= 1 - config.sensors.alpha)
    # Far outside [-1, 1]: the backend goes no further than the reflex's reach below -1 (the watchdog keeps
    # the controller itself inside [-1, 1]) nor beyond the motors' mechanical travel.
    backend.write(Command(np.full(11, -5.0)))
    for _ in range(100):
        backend.advance(0.01)
    m = backend.read()
    floor = -1.0 - config.safety.reflex_reach
    travel = config.backend_options().mechanical_half_range_m
    reachable = np.maximum(floor, -travel / backend.calibration.half_range_m)
    assert np.allclose(m.l, reachable, atol=2e-3) and np.all(m.l >= floor)
