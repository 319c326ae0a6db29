#!/usr/bin/env python3
"""Measure what the README promises: DEP step time, lockstep real-time factors, the CAN path.

    python tools/bench.py [--quick]

Targets: DEP step <= 20 us at n = 11; lockstep (``sim``) >= 50x real time; CAN reaction time (newest
status frame received -> last set-point frame sent, over the virtual bus) p99 <= 1 ms; 200 Hz with 11
muscles at <= 45 % load on classic CAN. Timings are printed, never asserted (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from drivers.protocol import Protocol, bus_load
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


def with_backend(config, name: str, **changes):
    backend = config.backend.model_copy(update={"name": name})
    return config.model_copy(update={"backend": backend, **changes})


def lockstep_rtf(config, seconds: float, repeats: int) -> float:
    factors = []
    for _ in range(repeats):
        backend = create_backend(config)
        loop = ControlLoop(config, backend)
        start = time.perf_counter()
        loop.run(duration_s=seconds, lockstep=True)
        factors.append(seconds / (time.perf_counter() - start))
        backend.close()
    return statistics.median(factors)


def physics_rtf(config, seconds: float) -> float:
    import mujoco

    backend = create_backend(with_backend(config, "sim"))
    start = time.perf_counter()
    mujoco.mj_step(backend.arm.model, backend.arm.data, int(seconds * 1000))
    return seconds / (time.perf_counter() - start)


def can_path(config, rate_hz: float, seconds: float) -> tuple[float, float, float]:
    """(reaction p50 ms, p99 ms, frames per simulated second) through the driver and emulated boards."""
    config = with_backend(config, "sim-can", rate_hz=rate_hz)
    backend = create_backend(config)
    frames_before = backend.emulator.frames_received
    sent = [0]
    real_send = backend.emulator.bus.send

    def counting_send(msg, timeout=None):
        sent[0] += 1
        real_send(msg, timeout)

    backend.emulator.bus.send = counting_send
    ControlLoop(config, backend).run(duration_s=seconds, lockstep=True)
    reaction = np.array(backend.reaction_times) * 1e3
    frames = (backend.emulator.frames_received - frames_before + sent[0]) / seconds
    backend.close()
    return float(np.percentile(reaction, 50)), float(np.percentile(reaction, 99)), frames


SUBSCRIBER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
lat = []
sub = s.declare_subscriber("myod/arm/state", lambda m: lat.append(time.time() - json.loads(m.payload.to_string())["stamp"]))
print("ready", flush=True)
time.sleep(float(sys.argv[2]))
s.close()
print(json.dumps(lat[len(lat) // 5:]))
"""


def zenoh_path(rate_hz: float, seconds: float) -> tuple[float, float, float, float]:
    """(publish cost us p50, p99; latency ms p50, p99 to a subscriber process) with the sim backend."""
    import json
    import socket
    import subprocess
    import sys

    from myod.zenoh_api import ZenohInterface

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    base = load_config()
    zenoh_options = base.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{port}"]})
    config = with_backend(base, "sim", rate_hz=rate_hz, zenoh=zenoh_options)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    iface = ZenohInterface(config, loop)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, f"tcp/127.0.0.1:{port}", str(seconds + 1.5)],
                           stdout=subprocess.PIPE, text=True)
    sub.stdout.readline()
    time.sleep(1.0)  # let it connect
    costs = []

    def publish(cycle) -> None:
        start = time.perf_counter()
        iface.on_cycle(cycle)
        costs.append(time.perf_counter() - start)

    loop.run(duration_s=seconds, on_cycle=publish)
    latencies = np.array(json.loads(sub.communicate(timeout=60)[0].strip().splitlines()[-1])) * 1e3
    iface.close()
    backend.close()
    costs = np.array(costs) * 1e6
    return (float(np.percentile(costs, 50)), float(np.percentile(costs, 99)),
            float(np.percentile(latencies, 50)), float(np.percentile(latencies, 99)))


def main() -> None:
    import logging

    logging.disable(logging.CRITICAL)  # the runs' own events are not the figures
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    args = parser.parse_args()
    steps, repeats, seconds = (500, 1, 5.0) if args.quick else (5000, 5, 60.0)
    print("DEP step (best of %d, %d steps each)" % (repeats, steps))
    for n in (11, 32, 128):
        target = "   target <= 20 us" if n == 11 else ""
        print(f"  n = {n:3d}: {dep_step_us(n, steps, repeats):7.1f} us{target}")
    config = load_config()
    repeats = 1 if args.quick else 3
    print(f"lockstep, default config, {seconds:g} s simulated (median of {repeats})")
    print(f"  sim (in process):       {lockstep_rtf(with_backend(config, 'sim'), seconds, repeats):6.1f}x real time"
          "   target >= 50x")
    print(f"  sim-can (through CAN):  {lockstep_rtf(config, seconds / 4, repeats):6.1f}x real time")
    print(f"  physics only:           {physics_rtf(config, seconds):6.1f}x real time   (MuJoCo 1 kHz, no Python)")
    protocol = Protocol()
    ids = [m.id for m in config.muscles]
    print(f"CAN, {len(ids)} muscles, virtual bus: reaction = newest status in -> last set point out"
          "   target p99 <= 1 ms")
    for rate in (100, 200, 500):
        p50, p99, frames = can_path(config, rate, 2.0 if args.quick else 10.0)
        load = bus_load(protocol, ids, rate)
        print(f"  {rate:3d} Hz: reaction p50 {p50:5.2f} ms  p99 {p99:5.2f} ms   {frames:6.0f} frames/s measured,"
              f" {load['frames_per_s']:6.0f} computed, worst-case load {100 * load['load']:5.1f} % of 1 Mbit/s"
              + ("   target <= 45 %" if rate == 200 else ""))
    print("Zenoh, sim backend in real time, state to a subscriber in another process (loopback)")
    for rate in (100, 200):
        c50, c99, l50, l99 = zenoh_path(rate, 2.0 if args.quick else 8.0)
        print(f"  {rate:3d} Hz: publish cost in the loop p50 {c50:5.0f} us  p99 {c99:5.0f} us   "
              f"latency p50 {l50:5.2f} ms  p99 {l99:5.2f} ms")


if __name__ == "__main__":
    main()
