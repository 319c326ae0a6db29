"""The virtual arm's true calibration, computed from its physics directly: the known answer that
``myod calibrate`` is tested against.

Here nothing goes through sensors, noise, quantisation, a bus, the loop or the watchdog: the motors are
placed exactly and the springs' true elongation is read. Same definitions as ``myod calibrate``:

- zero: the rest length at which the spring shows the pretension with the arm in its neutral posture
  (``VirtualArmSetup.home_m``, where the model was settled), counted from the motor's encoder zero;
- reaches (``--ranges alone``): with the arm free and every motor at its zero (settled), how far a muscle
  moved alone can be paid out until its spring falls to ``low_s``, and shortened until it rises to
  ``high_s``, each capped at ``travel_m``; found quasi-statically (small steps, each settled);
- reaches (``--ranges guided``): how much longer and shorter than in the neutral posture each tendon's path
  is over the poses the virtual hand visits (``backend.options.guide``), each capped at ``travel_m``: the
  geometry alone, with the humeral head where it rests.
"""

from __future__ import annotations

import mujoco
import numpy as np

from myod.config import Config
from sim_backend.backend import VirtualArmSetup

STEP_M = 0.00025
STEP_SETTLE_S = 0.3
REST_SETTLE_S = 10.0


def _neutral_arm(config: Config) -> VirtualArmSetup:
    """The virtual arm of ``config`` at rest in its neutral posture, with the default calibration."""
    options = config.backend_options().model_copy(update={"stand_s": 0.0, "initial_tilt_deg": 0.0, "guide": None})
    return VirtualArmSetup(config.model_copy(update={"muscles": [m.model_copy(update={"calibration": None})
                                                                for m in config.muscles]}), options)


def guided_travel(config: Config, travel_m: float) -> dict[str, dict[str, float]]:
    """Per connected config muscle: zero_m, and reach_out_m, reach_in_m from the geometry over the poses of
    the config's ``backend.options.guide``."""
    setup = _neutral_arm(config)
    arm, order = setup.arm, setup.order
    data = mujoco.MjData(arm.model)
    data.qpos[:] = arm.data.qpos
    mujoco.mj_fwdPosition(arm.model, data)
    neutral = data.ten_length[: arm.model.nu].copy()
    change = []
    for pose in config.backend_options().guide.poses():
        arm.set_pose(*pose, data=data)
        mujoco.mj_fwdPosition(arm.model, data)
        change.append(data.ten_length[: arm.model.nu] - neutral)
    longest, shortest = np.max(change, axis=0), np.min(change, axis=0)
    zero = setup.home_m - setup.encoder_zero_m
    return {m.name: {"zero_m": float(zero[i]), "reach_out_m": float(min(longest[i], travel_m)),
                     "reach_in_m": float(min(-shortest[i], travel_m))}
            for m, i in zip(config.muscles, order) if m.connected}


def true_calibration(config: Config, low_s: float, high_s: float, travel_m: float) -> dict[str, dict[str, float]]:
    """Per connected config muscle: zero_m, reach_out_m, reach_in_m."""
    setup = _neutral_arm(config)
    arm, home, order = setup.arm, setup.home_m, setup.order
    zero = home - setup.encoder_zero_m
    alpha = config.sensors.alpha
    spring_max = setup.calibration.spring_max_m
    arm.place_motors(home)
    arm.advance(REST_SETTLE_S)
    at_rest = arm.snapshot()

    def reach(i: int, direction: float, level_m: float) -> float:
        """How far muscle i (model index) moves in ``direction`` before its spring crosses ``level_m``."""
        arm.restore(at_rest)
        before = float(arm.spring_deflection()[i])
        if (before - level_m) * direction < 0:  # already beyond the level
            return 0.0
        moved = 0.0
        while moved < travel_m:
            target = home.copy()
            target[i] += direction * (moved + STEP_M)
            arm.command(target)
            arm.advance(STEP_SETTLE_S)
            now = float(arm.spring_deflection()[i])
            if (now - level_m) * (before - level_m) <= 0:
                return moved + STEP_M * (before - level_m) / (before - now)
            moved, before = moved + STEP_M, now
        return travel_m

    truth = {}
    for k, muscle in enumerate(config.muscles):
        if not muscle.connected:
            continue
        i = int(order[k])
        truth[muscle.name] = {
            "zero_m": float(zero[i]),
            "reach_out_m": reach(i, +1.0, (low_s + alpha) * spring_max[k]),
            "reach_in_m": reach(i, -1.0, (high_s + alpha) * spring_max[k]),
        }
    return truth
