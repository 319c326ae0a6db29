#!/usr/bin/env python3
"""A remote subscriber in a dozen lines: print a robot's state ten times a second.

    python tools/watch_state.py [tcp/HOST:7447] [ROBOT]
"""
import sys
import time

from myod.interfaces.client import MyodClient

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
robot = sys.argv[2] if len(sys.argv) > 2 else "arm"
with MyodClient(endpoint) as client:
    print("robots alive:", client.robots())
    client.subscribe_state(robot, lambda s: s["seq"] % 10 == 0 and print(
        f"{s['time']:8.2f} s  {s['state']:9}  kappa {s['kappa']:.3g}  s_min {min(s['s']):+.3f}"))
    while True:
        time.sleep(1)
