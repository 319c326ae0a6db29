#!/usr/bin/env python3
"""The behaviour report: every scenario in lockstep, several seeds, in parallel; a markdown table.

    python tools/experiments.py --seeds 3 --out /tmp/experiments --table docs/experiments-table.md \
        --figures docs/experiments

Each run is ``myod run --scenario NAME --backend sim --lockstep --seed S --record ...`` in a process of its
own (the very command a user types), then analysed with ``myod.analyze``. The measures are defined in
``measure`` below and explained in docs/experiments.md.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from myod import analyze  # noqa: E402
from sim_backend.scenarios import Bottle, Pendulum, load_scenario, scenario_names  # noqa: E402

WINDOW_S = 15.0  # the windows before and after a scheduled change


def run_one(name: str, seed: int, out: Path) -> dict:
    """Run and record one scenario with one seed, then measure it (in a worker process)."""
    scenario = load_scenario(name)
    path = out / f"{name}-s{seed}.mcap"
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "myod.cli", "--log-level", "error", "run", "--scenario", name,
                           "--backend", "sim", "--lockstep", "--seed", str(seed),
                           "--no-zenoh", "--record", str(path)], capture_output=True, text=True, cwd=REPO)
    if proc.returncode != 0:
        return {"scenario": name, "seed": seed, "error": proc.stderr.strip().splitlines()[-1:]}
    rec = analyze.load(path)
    row = {"scenario": name, "seed": seed, "path": str(path), "wall_s": time.monotonic() - started,
           **measure(rec, scenario)}
    return row


def _freq(rec: analyze.Recording) -> float:
    return analyze.dominant_frequency(analyze.principal_signal(rec.x), rec.rate_hz) if len(rec.t) > 8 else 0.0


def _spread(rec: analyze.Recording) -> float:
    return analyze.spread(rec.x)


def _pairs(rec: analyze.Recording) -> float:
    """Median number of dominant complex eigenpairs of C over the recording's controller messages."""
    return float(np.median([analyze.complex_pairs(e) for e in rec.eigenvalues])) if rec.eigenvalues else 0.0


def _resonant(rec: analyze.Recording, target_hz: float, tolerance: float = 0.25) -> tuple[float, float]:
    """Share of 5 s windows whose dominant frequency is within ``tolerance`` of ``target_hz``, and the
    longest such stretch (s): how long a shaking mode in resonance with the water lives."""
    _, freqs = analyze.frequency_over_time(rec)
    near = np.abs(freqs - target_hz) <= tolerance * target_hz
    return (float(near.mean()) if len(near) else 0.0), _longest_stretch_s(rec, near)


def _longest_shaking(rec: analyze.Recording, min_hz: float = 0.5, min_spread: float = 0.1) -> float:
    """Longest stretch (s) of 5 s windows with a shaking mode: dominant frequency above ``min_hz`` and the
    sensors swinging (mean spread above ``min_spread``), rather than slow changes of posture."""
    _, freqs = analyze.frequency_over_time(rec)
    n, starts = analyze.windows(rec)
    swinging = np.array([analyze.spread(rec.x[i:i + n]) > min_spread for i in starts])
    return _longest_stretch_s(rec, (freqs >= min_hz) & swinging)


def _longest_stretch_s(rec: analyze.Recording, flags: np.ndarray) -> float:
    """The longest run of consecutive flagged windows, in seconds (windows advance by half their length)."""
    longest = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    n, _ = analyze.windows(rec)
    return longest * max(1, n // 2) / rec.rate_hz


def _direction_change(a: analyze.Recording, b: analyze.Recording) -> float:
    """1 - |cos| between the principal directions of the sensor motion in two parts (0: same pattern)."""
    def direction(rec):
        x = np.nan_to_num(rec.x - np.nanmean(rec.x, axis=0))
        return np.linalg.svd(x, full_matrices=False)[2][0]
    return float(1.0 - abs(direction(a) @ direction(b)))


def measure(rec: analyze.Recording, scenario) -> dict:
    """The table's numbers for one run: common ones, then the scenario's own."""
    end = float(rec.t[-1])
    running = rec.between(0, end - 1.0)  # without the shutdown ramp
    alpha = rec.config.get("sensors", {}).get("alpha", 0.1)
    row = {
        "time_until_motion_s": analyze.time_until_motion(rec),
        "dominant_hz": _freq(running.between(end / 2, end)),
        "complex_pairs": _pairs(running.between(end - 1 - WINDOW_S, end)),
        "slack_fraction": float(np.mean(np.any(running.s <= -alpha + 1e-9, axis=1))),
        "dislocations": rec.dislocations or 0,
        "spread": _spread(running),
    }
    physics = scenario.physics("x")
    marks = scenario.measure
    stop = end - 1.0
    if "changed_at" in marks:
        t = marks["changed_at"]
        before, after = running.between(t - WINDOW_S, t), running.between(t + 5, t + 5 + WINDOW_S)
        row |= {"hz_before": _freq(before), "hz_after": _freq(after), "spread_before": _spread(before),
                "spread_after": _spread(after), "pattern_change": _direction_change(before, after)}
    if isinstance(physics.load, Pendulum):
        t_w, weight = rec.truth_series("weight_position_m")
        t = marks.get("changed_at", stop)
        first = weight[(t_w >= t - WINDOW_S) & (t_w < t), :2]
        last = weight[(t_w >= stop - WINDOW_S) & (t_w < stop), :2]
        row |= {"circularity_before": analyze.circularity(first), "circularity_end": analyze.circularity(last),
                "pendulum_hz": math.sqrt(9.81 / physics.load.length_m) / (2 * math.pi),
                "orbit_radius_m": float(np.sqrt(np.mean(np.sum((last - last.mean(axis=0)) ** 2, axis=1))))
                if len(last) else 0.0}
    if isinstance(physics.load, Bottle):
        slosh_hz = physics.load.slosh_frequency_hz()
        share, longest = _resonant(running, slosh_hz)
        _, slosh = rec.truth_series("slosh_m")
        row |= {"slosh_hz": slosh_hz, "resonant_share": share, "resonant_longest_s": longest,
                "shaking_longest_s": _longest_shaking(running),
                "slosh_std_mm": 1000 * float(np.std(slosh[:, 0])) if len(slosh) else 0.0}
    if "imposed_hz" in scenario.measure:
        t1 = marks["released_at"]
        imposed, after = running.between(t1 - WINDOW_S, t1), running.between(t1 + 2, t1 + 2 + WINDOW_S)
        row |= {"imposed_hz": scenario.measure["imposed_hz"], "hz_imposed": _freq(imposed),
                "hz_after_release": _freq(after), "hz_end": _freq(running.between(stop - WINDOW_S, stop)),
                "pattern_kept": 1.0 - _direction_change(imposed, after)}
    return row


# -- the table -------------------------------------------------------------------------------------
def _stat(values: list, digits: int = 2) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "never"
    med = statistics.median(values)
    if len(values) == 1 or min(values) == max(values):
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(values):.{digits}f}–{max(values):.{digits}f})"


SPECIFIC = [  # (key, label, digits): the scenario-specific measures, where present
    ("pendulum_hz", "pendulum", 2), ("circularity_before", "circularity before change", 2),
    ("circularity_end", "circularity at end", 2), ("orbit_radius_m", "orbit radius m", 3),
    ("slosh_hz", "slosh Hz", 2), ("resonant_share", "share near slosh Hz", 2),
    ("resonant_longest_s", "longest near slosh s", 1), ("shaking_longest_s", "longest shaking s", 1),
    ("slosh_std_mm", "slosh std mm", 1),
    ("imposed_hz", "imposed Hz", 2), ("hz_imposed", "Hz while imposed", 2),
    ("hz_after_release", "Hz after release", 2), ("pattern_kept", "pattern kept", 2), ("hz_end", "Hz at end", 2),
    ("hz_before", "Hz before", 2), ("hz_after", "Hz after", 2), ("spread_before", "spread before", 2),
    ("spread_after", "spread after", 2), ("pattern_change", "pattern change", 2),
]


def table(rows: list[dict], seeds: int) -> str:
    by = {}
    for row in rows:
        by.setdefault(row["scenario"], []).append(row)
    lines = [f"Median over {seeds} seed(s), (min–max) where they differ.", "",
             "| scenario | time until motion s | dominant Hz (2nd half) | complex pairs (end) | slack fraction "
             "| dislocations | scenario measures |",
             "|---|---|---|---|---|---|---|"]
    for name in sorted(by):
        group = [r for r in by[name] if "error" not in r]
        if not group:
            lines.append(f"| {name} | failed: {by[name][0]['error']} | | | | | |")
            continue
        col = lambda key, d=2: _stat([r.get(key) for r in group], d)  # noqa: E731
        specific = "; ".join(f"{label} {col(key, d)}" for key, label, d in SPECIFIC if key in group[0])
        lines.append(f"| {name} | {col('time_until_motion_s', 1)} | {col('dominant_hz')} | {col('complex_pairs', 1)} "
                     f"| {col('slack_fraction', 3)} | {sum(r['dislocations'] for r in group)} | {specific} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--scenarios", help="comma-separated (default: all in configs/scenarios)")
    parser.add_argument("--out", default="experiments-out", help="recordings go here (not into git)")
    parser.add_argument("--table", help="also write the markdown table to this file")
    parser.add_argument("--figures", metavar="DIR", help="an overview figure of seed 0 of each scenario: DIR/NAME.png")
    args = parser.parse_args(argv)
    names = args.scenarios.split(",") if args.scenarios else scenario_names()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(n, s) for n in names for s in range(args.seeds)]
    rows = []
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns) as progress, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        task = progress.add_task("scenarios x seeds", total=len(jobs))
        futures = {pool.submit(run_one, n, s, out): (n, s) for n, s in jobs}
        for future in as_completed(futures):
            row = future.result()
            rows.append(row)
            progress.console.print(f"{row['scenario']} seed {row['seed']}: "
                                   + (f"failed: {row['error']}" if "error" in row else f"{row['wall_s']:.0f} s"))
            progress.advance(task)
    text = table(rows, args.seeds)
    print(text)
    if args.table:
        Path(args.table).write_text(text)
    if args.figures:
        for row in sorted(rows, key=lambda r: r["scenario"]):
            if row["seed"] == 0 and "error" not in row:
                analyze.overview(analyze.load(row["path"]), Path(args.figures) / f"{row['scenario']}.png",
                                 f"{row['scenario']} (seed 0)")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
