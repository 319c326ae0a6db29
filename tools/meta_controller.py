#!/usr/bin/env python3
"""A meta-controller over myod's public API: a software handshake (docs/experiments.md, "Meta-controller").

Der & Martius end with a perspective: near the critical gain the self-organised arm holds latent patterns,
and a second controller could steer it toward one "by just superimposing additional motor signals", as a
hand does in the handshake. This is that second controller, as a user would write it: it starts
``myod run`` (the virtual arm, real time, recording), talks to it only through ``MyodClient`` over Zenoh,
superimposes a rhythm on two antagonist muscles for a while, lets go, and measures from the recording how
long the arm keeps the rhythm by itself, against the same seed's run with no nudge (started beside it).

    python tools/meta_controller.py --seeds 3 --out /tmp/meta --table docs/experiments-meta.md

The rhythm is "kept" while its component at the nudged frequency stays above half of what the arm
carried on its own just after the release (2 to 6 s after the last nudged cycle) and holds half of the
sensors' swing (``myod.analysis.measures.rhythm_kept_s``); the control is judged against the same amplitude.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from myod.analysis import analyze, measures  # noqa: E402
from myod.interfaces.client import MyodClient, MyodError  # noqa: E402

# The controller the handshake runs with: DEP with its periodicity term at 2 s (the paper's extension for
# rhythmic behaviour), just below its own critical gain (myod explore finds it near 0.15: docs/explore.md).
SETTINGS = ["dep.kappa=0.14", "dep.tau=200", "dep.periodicity.enabled=true", "dep.periodicity.period_steps=200"]
PAIR = ("shoulder_front", "shoulder_back")  # pushed in antiphase: a forward-back swing
OWN_FROM_S, OWN_TO_S = 2.0, 6.0  # after the release: the rhythm the arm carries by itself
RENEW_S, LEASE_S, ROW_S = 0.25, 0.5, 0.02  # the client renews a 0.6 s pattern every 0.25 s
STALE_S = 5.0  # no state for this long: the daemon is gone


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_daemon(seed: int, record: Path, args: argparse.Namespace) -> tuple[subprocess.Popen, str]:
    """``myod run`` on the virtual arm in real time, recording, listening on a port of its own."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [sys.executable, "-m", "myod.cli", "--log-level", "warning", "run", "--backend", "sim",
               "--seed", str(seed), "--duration", f"{args.duration:g}", "--zenoh-listen", endpoint,
               "--record", str(record)]
    for setting in SETTINGS + args.set:
        command += ["--set", setting]
    return subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True), endpoint


def wait_running(client: MyodClient, robot: str, timeout_s: float = 60.0) -> None:
    """Until the daemon publishes a RUNNING state."""
    running = threading.Event()
    client.subscribe_state(robot, lambda state: running.set() if state["state"] == "RUNNING" else None)
    if not running.wait(timeout_s):
        raise MyodError(f"no RUNNING state from {robot} within {timeout_s:g} s")


def conduct(client: MyodClient, robot: str, args: argparse.Namespace) -> int:
    """Superimpose the rhythm from robot time ``--on`` to ``--off`` (the daemon's clock, followed by the
    state messages), renewing a short pattern every RENEW_S; then stop sending (the lease lets it decay).
    Returns the number of requests the daemon took."""
    latest = {"time": 0.0, "at": time.monotonic()}
    client.subscribe_state(robot, lambda state: latest.update(time=state["time"], at=time.monotonic()))
    taken = 0
    rows_ahead = round((RENEW_S + 0.35) / ROW_S)
    while latest["time"] < args.off:
        if time.monotonic() - latest["at"] > STALE_S:
            raise MyodError(f"no state from {robot} for {STALE_S:g} s: the daemon stopped")
        t = latest["time"]
        if t >= args.on:
            rows = []
            for j in range(rows_ahead):
                v = args.amplitude * math.sin(2 * math.pi * args.frequency * (t - args.on + j * ROW_S))
                rows.append({PAIR[0]: v, PAIR[1]: -v})
            client.nudge(robot, pattern=rows, dt_s=ROW_S, lease_s=LEASE_S)
            taken += 1
        time.sleep(RENEW_S)
    return taken


def run_seed(seed: int, out: Path, args: argparse.Namespace) -> dict:
    """The nudged run and its control (no nudge, same seed), side by side in real time; both measured."""
    nudged_path, control_path = out / f"nudged-s{seed}.mcap", out / f"control-s{seed}.mcap"
    nudged, endpoint = start_daemon(seed, nudged_path, args)
    control, _ = start_daemon(seed, control_path, args)
    try:
        with MyodClient(endpoint, timeout_s=5.0) as client:
            wait_running(client, "arm")
            taken = conduct(client, "arm", args)
        for proc in (nudged, control):
            _, err = proc.communicate(timeout=args.duration + 120)
            if proc.returncode != 0:
                raise RuntimeError(f"myod run exited {proc.returncode}: {err.strip().splitlines()[-1:]}")
    finally:
        for proc in (nudged, control):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=30)
    return {"seed": seed, "requests": taken, **measure(analyze.load(nudged_path), analyze.load(control_path), args)}


def measure(nudged: analyze.Recording, control: analyze.Recording, args: argparse.Namespace) -> dict:
    """How long each run keeps the nudged rhythm after the release, judged against the amplitude the
    nudged arm carried by itself just after it; and the safety record of both."""
    if not nudged.nudged.any():
        raise RuntimeError("the recording holds no nudged cycle: the daemon took no signal")
    release = float(nudged.t[nudged.nudged][-1])
    f, rate = args.frequency, nudged.rate_hz
    own, share = measures.rhythm(measures.principal_signal(nudged.between(release + OWN_FROM_S, release + OWN_TO_S).x),
                                 rate, f)
    row = {"release_s": round(release, 2), "own_amplitude": round(own, 4), "own_share": round(share, 2)}
    for name, rec in (("nudged", nudged), ("control", control)):
        after = rec.between(release, float(rec.t[-1]) - 1.5)  # before the shutdown ramp
        signal = measures.principal_signal(after.x)
        row[f"{name}_kept_s"] = measures.rhythm_kept_s(signal, rate, f, 0, own) if own > 0 else 0.0
        row[f"{name}_amplitude_after"] = round(measures.rhythm(measures.principal_signal(
            after.between(release + OWN_FROM_S, release + OWN_TO_S).x), rate, f)[0], 4)
        row[f"{name}_dislocations"] = rec.dislocations
        states = rec.between(0.0, float(rec.t[-1]) - 1.5).states  # the shutdown ramp is no trip
        row[f"{name}_left_running"] = sum(a == "RUNNING" and b != "RUNNING" for a, b in zip(states, states[1:]))
        row[f"{name}_slack_fraction"] = round(analyze.slack_fraction(rec), 4)
    row["kept_longer"] = row["nudged_kept_s"] > row["control_kept_s"]
    return row


def table(rows: list[dict], args: argparse.Namespace) -> str:
    lines = [f"Nudge: {args.amplitude:g} in antiphase on {PAIR[0]} / {PAIR[1]} at {args.frequency:g} Hz from "
             f"{args.on:g} to {args.off:g} s; controller {' '.join(SETTINGS + args.set)}; {args.duration:g} s a run.", "",
             "| seed | kept after the release, s (nudged / control) | amplitude at f 2-6 s after (nudged / control) "
             "| share at f | trips (nudged / control) | dislocations | slack fraction (nudged / control) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['nudged_kept_s']:.1f} / {r['control_kept_s']:.1f} | "
                     f"{r['nudged_amplitude_after']:.3f} / {r['control_amplitude_after']:.3f} | {r['own_share']:.2f} | "
                     f"{r['nudged_left_running']} / {r['control_left_running']} | "
                     f"{r['nudged_dislocations']} / {r['control_dislocations']} | "
                     f"{r['nudged_slack_fraction']:.3f} / {r['control_slack_fraction']:.3f} |")
    kept = sum(r["kept_longer"] for r in rows)
    lines += ["", f"Kept longer than the control in {kept} of {len(rows)} seeds."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", required=True, type=Path, help="recordings and results.json go here")
    parser.add_argument("--table", type=Path, help="also write the markdown table here")
    parser.add_argument("--frequency", type=float, default=0.5, help="Hz (default: the periodicity term's 2 s)")
    parser.add_argument("--amplitude", type=float, default=0.3, help="per muscle, in y units (the daemon clips "
                        "at nudge_max)")
    parser.add_argument("--on", type=float, default=10.0, help="robot time the nudge starts, s")
    parser.add_argument("--off", type=float, default=25.0, help="robot time it stops, s")
    parser.add_argument("--duration", type=float, default=75.0, help="robot time of each run, s")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="more controller settings for both runs (after the ones above)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in range(args.seeds):
        print(f"seed {seed}: nudged run and control, {args.duration:g} s in real time ...", flush=True)
        try:
            rows.append(run_seed(seed, args.out, args))
        except (MyodError, RuntimeError) as exc:
            print(f"meta_controller: seed {seed}: {exc}", file=sys.stderr)
            return 1
    (args.out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
    text = table(rows, args)
    print(text)
    if args.table:
        args.table.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
