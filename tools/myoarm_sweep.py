#!/usr/bin/env python3
"""How much the MyoMuscle arm's unknowns move its safety results (docs/virtual-arm.md, the sweep table).

For each value of each unknown, changed alone from configs/sim-myoarm.yaml (in process, lockstep): a
hostile controller paying every tendon out (bias +1) with the watchdog off and on, and DEP with it on.
One JSON line per row: dislocations, the farthest the ball got from its seat, the final state, the
share of cycles with a slack tendon, the motion amplitude of x (as ``myod run``'s summary).

    python tools/myoarm_sweep.py [--seconds 20] [--dep-seconds 60] [--only KEY ...]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from myod.config import parse_config, set_dotted  # noqa: E402
from myod.control.loop import ControlLoop  # noqa: E402
from myod.registry import create_backend  # noqa: E402

UNKNOWNS = {
    "backend.options.socket.rim_deg": [45, 55, 65],
    "backend.options.motor_half_range_m": [0.012, 0.016, 0.02],
    "sensors.alpha": [0.05, 0.1, 0.2],
    "backend.options.myomuscle_spring.c4_m": [0.035],
    "backend.options.spring_noise_m": [0.0],
    "backend.options.muscle_unit_kg": [0.0, 0.8],
    "backend.options.routing_friction_n": [1.0, 5.0],
    "backend.options.upper_arm_kg": [1.18],  # Roboy 2.0's arm, the closest relative with numbers
    "backend.options.forearm_kg": [1.42],
    "seed": [1, 2],
}
# Through the emulated Myorobotics motor boards (configs/motorboard-myoarm-sim.yaml): the units' real
# spindle against the 4.5 mm the host assumes (Roboy's models use 4.5, 5 and 5.5 mm).
MOTOR_BOARD_UNKNOWNS = {
    "backend.options.motors.spindle_radius_m": [0.0045, 0.005, 0.0055],
}


def config_with(change: dict, motor_boards: bool = False):
    """configs/sim-myoarm.yaml on the in-process backend (or the motor-board config on its emulated boards),
    with ``change`` (dotted keys) made."""
    data = yaml.safe_load((REPO / "configs" / ("motorboard-myoarm-sim.yaml" if motor_boards else
                                               "sim-myoarm.yaml")).read_text())
    if not motor_boards:
        data["backend"]["name"] = "sim"
    data.setdefault("zenoh", {})["enabled"] = False
    for dotted, value in change.items():
        set_dotted(data, dotted, value)
    return parse_config(data)


def run(change: dict, hostile: bool, seconds: float, motor_boards: bool = False) -> dict:
    config = config_with(change, motor_boards)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    if hostile:
        loop.controller.step = lambda x: np.ones(len(x))
    farthest = [0.0]

    def on_cycle(_cycle) -> None:
        head = np.asarray(backend.ground_truth()["shoulder_displacement_m"])
        farthest[0] = max(farthest[0], float(np.sqrt(head @ head)))

    loop.run(duration_s=seconds, lockstep=True, on_cycle=on_cycle)
    return {"dislocations": backend.ground_truth()["dislocations"], "head_max_mm": round(1000 * farthest[0], 1),
            "state": loop.supervisor.state.name, "slack": round(loop.stats.slack_fraction, 3),
            "motion_x": round(loop.stats.motion_amplitude, 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="each hostile run")
    parser.add_argument("--dep-seconds", type=float, default=60.0, help="each DEP run")
    parser.add_argument("--only", nargs="+", metavar="KEY", choices=sorted({*UNKNOWNS, *MOTOR_BOARD_UNKNOWNS}),
                        help="only these unknowns (default: all)")
    args = parser.parse_args()
    logging.disable(logging.CRITICAL)
    rows = [(key, values, False) for key, values in UNKNOWNS.items()]
    rows += [(key, values, True) for key, values in MOTOR_BOARD_UNKNOWNS.items()]
    for key, values, motor_boards in rows:
        if args.only and key not in args.only:
            continue
        for value in values:
            change = {key: value}
            print(json.dumps({"vary": key, "value": value,
                              "hostile_off": run({**change, "safety.enabled": False}, True, args.seconds, motor_boards),
                              "hostile_on": run(change, True, args.seconds, motor_boards),
                              "dep_on": run(change, False, args.dep_seconds, motor_boards)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
