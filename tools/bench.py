#!/usr/bin/env python3
"""Measure what the README promises: DEP step time and the virtual arm's lockstep real-time factor.

    python tools/bench.py [--quick]

Targets (issue 2): DEP step <= 20 us at n = 11; lockstep >= 50x real time. Timings are best-of-N
medians on whatever machine runs this; they are printed, never asserted (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from myod.backend import create_backend
from myod.config import load_config
from myod.dep import DEP
from myod.loop import ControlLoop


def dep_step_us(n: int, steps: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    xs = np.cumsum(rng.normal(0, 0.01, (steps, n)), axis=0)
    best = []
    for _ in range(repeats):
        dep = DEP(n, n, kappa=1.0, tau=40.0)
        start = time.perf_counter()
        for x in xs:
            dep.step(x)
        best.append((time.perf_counter() - start) / steps * 1e6)
    return min(best)


def lockstep_rtf(seconds: float, repeats: int) -> tuple[float, float]:
    """(real-time factor of the whole loop, of the physics alone) for the default config."""
    config = load_config()
    factors = []
    for _ in range(repeats):
        loop = ControlLoop(config, create_backend(config))
        start = time.perf_counter()
        loop.run(duration_s=seconds, lockstep=True)
        factors.append(seconds / (time.perf_counter() - start))
    backend = create_backend(config)
    import mujoco

    start = time.perf_counter()
    mujoco.mj_step(backend.arm.model, backend.arm.data, int(seconds * 1000))
    physics = seconds / (time.perf_counter() - start)
    return statistics.median(factors), physics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    args = parser.parse_args()
    steps, repeats, seconds = (500, 1, 5.0) if args.quick else (5000, 5, 60.0)
    print("DEP step (best of %d, %d steps each)" % (repeats, steps))
    for n in (11, 32, 128):
        target = "   target <= 20 us" if n == 11 else ""
        print(f"  n = {n:3d}: {dep_step_us(n, steps, repeats):7.1f} us{target}")
    rtf, physics = lockstep_rtf(seconds, 3 if not args.quick else 1)
    print(f"lockstep, default config, {seconds:g} s simulated")
    print(f"  whole loop:   {rtf:6.1f}x real time   target >= 50x")
    print(f"  physics only: {physics:6.1f}x real time   (MuJoCo at 1 kHz, no Python per step)")


if __name__ == "__main__":
    main()
