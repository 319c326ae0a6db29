#!/usr/bin/env python3
"""The behaviour report: every scenario and its control in lockstep, several seeds, in parallel; a
markdown table of the measures and a verdict per claim (reproduced only where it differs from the control).

    python tools/experiments.py --seeds 3 --out /tmp/experiments --table docs/experiments-results.md \
        --figures docs/experiments

Each run is ``myod run --scenario NAME --backend sim --lockstep --seed S --record ...`` in a process of its
own (the very command a user types), then measured with ``myod.analysis.measures`` (each measure has a known answer
in tests/test_measures.py). ``--set dep.tau=100`` runs every scenario with another controller setting (the
same one for all). The measures and verdict rules are explained in docs/experiments.md.
"""

from __future__ import annotations

import argparse
import functools
import math
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import yaml
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from myod.analysis import analyze, measures  # noqa: E402
from myod.config import apply_settings  # noqa: E402
from myod.service.realtime import usable_cpus  # noqa: E402
from sim_backend.scenarios import Bottle, Pendulum, StringLength, load_scenario, scenario_names  # noqa: E402

WINDOW_S = 15.0  # the windows before and after a scheduled change
LOCK_WINDOW_S = 30.0  # a mode locked to the load must last this long
LOCK_BAND = 0.1  # ... within +-10 % of the load's own frequency
LAG_SPREAD_S = 0.1  # ... with the force -> command lag this steady over 5 s windows
ROUND = 0.5  # an orbit is round over 2.5 periods at this minor/major ratio
KEPT_S = 10.0  # an imposed rhythm kept this long after the release
# The string sweep: the pendulum with one string length for a whole run each. 3 cm is the weight held at
# the hand (its own frequency, 2.9 Hz, is far above the arm's band): the mass without the pendulum.
STRING_SWEEP_M = (0.03, 0.18, 0.25, 0.35, 0.5, 0.7)
SWEEP_S = 60.0


# -- one run ---------------------------------------------------------------------------------------
def recording_process_for(jobs: int, cores: int | None = None) -> str:
    """``process.recording_process`` for ``jobs`` recorded runs at once: a recording's own process only
    pays where a core would otherwise idle. With as many runs as cores it costs CPU the others need
    (measured on 2 cores, two 60 s runs at once: 12.0-12.8x each with it, 18.3-18.9x without)."""
    cores = cores or usable_cpus()
    return "lockstep" if 2 * jobs <= cores else "never"


def run_one(name: str, seed: int, out: Path, config: Path | None, reuse: bool = False,
            duration_s: float | None = None, recording_process: str = "lockstep") -> dict:
    """Run and record one scenario with one seed, then measure it (in a worker process); with ``reuse``
    a recording already in ``out`` is measured again instead. ``recording_process``: where the recording
    is written (``recording_process_for``)."""
    path = out / f"{Path(name).stem}-s{seed}.mcap"
    started = time.monotonic()
    if reuse and path.is_file():
        return {"scenario": name, "seed": seed, "path": str(path), "wall_s": 0.0,
                **measure(analyze.load(path), family_of(name))}
    command = [sys.executable, "-m", "myod.cli", "--log-level", "error", "run", "--scenario", name, "--backend", "sim",
               "--lockstep", "--seed", str(seed), "--no-zenoh", "--record", str(path),
               "--set", f"process.recording_process={recording_process}"]
    if config is not None:
        command[command.index("run") + 1:command.index("run") + 1] = ["--config", str(config)]
    if duration_s is not None:
        command += ["--duration", f"{duration_s:g}"]
    proc = subprocess.run(command, capture_output=True, text=True, cwd=REPO)
    if proc.returncode != 0:
        return {"scenario": name, "seed": seed, "error": proc.stderr.strip().splitlines()[-1:]}
    rec = analyze.load(path)
    return {"scenario": name, "seed": seed, "path": str(path), "wall_s": time.monotonic() - started,
            **measure(rec, family_of(name))}


@functools.cache
def family_of(name: str) -> str:
    """The scenario a control belongs to (its measures are taken at that scenario's targets and times)."""
    for other in scenario_names():
        if load_scenario(other).control == name:
            return other
    return name


def principal_peak(rec: analyze.Recording) -> measures.Peak:
    return measures.spectral_peak(measures.principal_signal(rec.x), rec.rate_hz)


def rotation_share(rec: analyze.Recording, near_hz: float | None = None) -> float:
    """Share of L-bar snapshots led by a rotation in the motion band (within LOCK_BAND of ``near_hz``)."""
    if not rec.lbar:
        return 0.0
    found = [measures.dominant_rotation(e, rec.rate_hz, rec.theta) for e in rec.lbar]
    hits = [r for r in found if r is not None and (near_hz is None or abs(r.frequency_hz / near_hz - 1) <= LOCK_BAND)]
    return len(hits) / len(found)


def pendulum_window(rec: analyze.Recording, f0: float) -> dict:
    """The four signs of a mode locked to a pendulum of frequency f0 in one stretch of a run."""
    signal = measures.principal_signal(rec.x)
    peak = measures.spectral_peak(signal, rec.rate_hz)
    moving = [i for i in range(rec.s.shape[1]) if np.nanstd(rec.y[:, i]) > 1e-3]
    spreads = [measures.lag_spread_s(rec.s[:, i], rec.y[:, i], rec.rate_hz, 5.0, 0.5 / f0) for i in moving]
    ratios = analyze.orbit_ratios(rec, 1.0 / f0)
    row = {"hz": peak.frequency_hz, "near": measures.share_near(signal, rec.rate_hz, f0, LOCK_BAND),
           "lag_spread": float(np.median(spreads)) if spreads else math.inf,
           "round": float(np.mean(ratios >= ROUND)) if len(ratios) else 0.0,
           "rotation": rotation_share(rec, f0)}
    row["locked"] = (abs(row["hz"] / f0 - 1) <= LOCK_BAND and row["lag_spread"] < LAG_SPREAD_S
                     and row["round"] >= 0.5 and row["rotation"] >= 0.5)
    return row


def locked_phase(rec: analyze.Recording, t0: float, t1: float, f0: float) -> dict:
    """pendulum_window over 30 s windows (every 5 s) of [t0, t1): how long the mode was locked (the span
    the locked windows cover) and the medians of the four signs."""
    rows, starts = [], np.arange(t0, t1 - LOCK_WINDOW_S + 1e-9, 5.0)
    for start in starts:
        rows.append(pendulum_window(rec.between(start, start + LOCK_WINDOW_S), f0))
    covered = set()
    for start, row in zip(starts, rows):
        if row["locked"]:
            covered.update(range(int(start), int(start + LOCK_WINDOW_S)))
    median = lambda key: float(np.median([r[key] for r in rows])) if rows else 0.0  # noqa: E731
    signs = ("hz", "near", "lag_spread", "round", "rotation")
    return {"locked_s": float(len(covered)), **{k: median(k) for k in signs}}


def measure(rec: analyze.Recording, family: str) -> dict:
    """The table's numbers for one run, at the targets and times of its family's scenario."""
    scenario = load_scenario(family)
    physics = scenario.physics(family)
    end = float(rec.t[-1])
    stop = end - 1.0
    running = rec.between(0, stop)  # without the shutdown ramp
    second_half = running.between(end / 2, stop)
    peak = principal_peak(second_half)
    row = {
        "time_until_motion_s": analyze.time_until_motion(rec),
        "dominant_hz": peak.frequency_hz, "peak_share": peak.share, "rotation_share": rotation_share(second_half),
        "slack_fraction": analyze.slack_fraction(running),
        "dislocations": rec.dislocations or 0,
        "trip_s": first_trip_s(rec),
    }
    marks = scenario.measure
    if isinstance(physics.load, Pendulum):
        f_long = physics.load.frequency_hz()
        change = marks.get("changed_at", stop)
        long = locked_phase(running, 10.0, change, f_long)
        row |= {"pendulum_hz": f_long, **{f"long_{k}": v for k, v in long.items()}}
        short = [a for a in physics.schedule if isinstance(a, StringLength)]
        if short:
            f_short = physics.load.frequency_hz(short[0].length_m)
            after = locked_phase(running, change + short[0].ramp_s + 3.0, stop, f_short)
            row |= {"short_pendulum_hz": f_short, **{f"short_{k}": v for k, v in after.items()}}
    if isinstance(physics.load, Bottle):
        slosh_hz = physics.load.slosh_frequency_hz()
        _, slosh = rec.truth_series("slosh_m")
        row |= {"slosh_hz": slosh_hz, "shaking_longest_s": analyze.longest_shaking(running),
                "near_slosh": measures.share_near(measures.principal_signal(second_half.x), rec.rate_hz, slosh_hz),
                "slosh_std_mm": 1000 * float(np.std(slosh[:, 0])) if len(slosh) else 0.0}
    if "changed_at" in marks and not isinstance(physics.load, Pendulum):
        t = marks["changed_at"]
        before, after = running.between(t - WINDOW_S, t), running.between(t + 5, t + 5 + WINDOW_S)
        row |= {"peak_share_before": principal_peak(before).share, "hz_before": principal_peak(before).frequency_hz,
                "hz_after": principal_peak(after).frequency_hz,
                "pattern_change": 1.0 - measures.direction_similarity(before.x, after.x)}
    return row


def first_trip_s(rec: analyze.Recording) -> float | None:
    """When the run left RUNNING before its shutdown ramp (a safety trip), or None."""
    ramp_s = rec.config.get("safety", {}).get("hold_ramp_s", 1.0) + 0.3
    early = [t for t, state in zip(rec.t, rec.states) if state != "RUNNING" and t < rec.t[-1] - ramp_s]
    after_start = [t for t in early if t > 0.5]  # INIT is not a trip
    return float(after_start[0]) if after_start else None


def handshake_kept(scenario_path: str, control_path: str, family: str) -> tuple[float, float]:
    """How long after the release the imposed rhythm is kept, in the run and in its control (same seed),
    and (the measure's own check) how long it is found in the last 15 s while imposed; the rhythm's
    amplitude is the one the sensors showed while it was imposed (in the run)."""
    marks = load_scenario(family).measure
    f, release = marks["imposed_hz"], marks["released_at"]
    imposed = analyze.load(scenario_path)
    reference = imposed.between(release - WINDOW_S, release)
    amplitude, _ = measures.rhythm(measures.principal_signal(reference.x), imposed.rate_hz, f)
    kept = []
    for rec in (imposed, analyze.load(control_path)):
        after = rec.between(release, float(rec.t[-1]) - 1.0)
        kept.append(measures.rhythm_kept_s(measures.principal_signal(after.x), rec.rate_hz, f, 0, amplitude))
    while_imposed = measures.rhythm_kept_s(measures.principal_signal(reference.x), imposed.rate_hz, f, 0, amplitude)
    return kept[0], kept[1], while_imposed


def string_sweep_files(out: Path) -> list[str]:
    """Scenario files (in OUT/strings) of the pendulum with each STRING_SWEEP_M length, kept for the run."""
    folder = out / "strings"
    folder.mkdir(parents=True, exist_ok=True)
    mass = Pendulum.model_validate(load_scenario("pendulum").load).mass_kg
    paths = []
    for length in STRING_SWEEP_M:
        path = folder / f"pendulum-string-{100 * length:g}cm.yaml"
        path.write_text(yaml.safe_dump({"description": f"the pendulum on a {100 * length:g} cm string, kept",
                                        "duration_s": SWEEP_S,
                                        "load": {"type": "pendulum", "mass_kg": mass, "length_m": length}}))
        paths.append(str(path))
    return paths


def sweep_table(rows: list[dict]) -> tuple[str, str]:
    """The mode's frequency against the pendulum's, one row per string length; and the verdict line:
    at how many lengths the mode locks to that pendulum (30 s in 2 of 3 seeds), and the slope of the
    mode's frequency over the pendulum's (1: it follows the string; 0: the string does not matter)."""
    by = group(rows)
    lines = ["| string | pendulum Hz | mode Hz | power near pendulum Hz | locked s | seeds locked | slack fraction |",
             "|---|---|---|---|---|---|---|"]
    points, locked_lengths, hanging = [], 0, 0
    for name in sorted(by, key=lambda n: load_scenario(n).load["length_m"]):
        good = [r for r in by[name] if "error" not in r]
        if not good:
            lines.append(f"| {Path(name).stem} | failed: {by[name][0]['error']} | | | | | |")
            continue
        length = load_scenario(name).load["length_m"]
        hits = sum(r["long_locked_s"] >= LOCK_WINDOW_S for r in good)
        held = length == STRING_SWEEP_M[0]
        if not held:
            hanging += 1
            locked_lengths += _word(hits, len(good)) == "reproduced"
            points.append((good[0]["pendulum_hz"], statistics.median(_values(good, "long_hz"))))
        label = f"{100 * length:g} cm" + (" (weight held at the hand)" if held else "")
        lines.append(f"| {label} | {good[0]['pendulum_hz']:.2f} | {_stat(_values(good, 'long_hz'))} "
                     f"| {_stat(_values(good, 'long_near'))} | {_stat(_values(good, 'long_locked_s'), 0)} "
                     f"| {hits} of {len(good)} | {_stat(_values(good, 'slack_fraction'), 3)} |")
    slope = round(float(np.polyfit(*zip(*points), 1)[0]), 2) + 0.0 if len(points) >= 2 else math.nan  # no "-0.00"
    verdict = (f"The mode locks to the pendulum at {locked_lengths} of {hanging} string lengths; its frequency "
               f"moves by {slope:.2f} Hz per Hz of the pendulum's (1: it follows the string, 0: the string "
               "does not matter).")
    return "\n".join(lines) + "\n", verdict


# -- the table and the verdicts --------------------------------------------------------------------
def _stat(values: list, digits: int = 2) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "never"
    med = statistics.median(values)
    if len(values) == 1 or min(values) == max(values):
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(values):.{digits}f}–{max(values):.{digits}f})"


SPECIFIC = [  # (key, label, digits): the scenario-specific measures, where present
    ("pendulum_hz", "pendulum Hz", 2), ("long_locked_s", "locked s", 0), ("long_hz", "Hz", 2),
    ("long_near", "power near pendulum Hz", 2), ("long_lag_spread", "lag spread s", 2),
    ("long_round", "round windows", 2), ("long_rotation", "L-bar at pendulum Hz", 2),
    ("short_pendulum_hz", "short string Hz", 2), ("short_locked_s", "locked s (short)", 0),
    ("short_hz", "Hz (short)", 2), ("short_near", "power near (short)", 2),
    ("slosh_hz", "slosh Hz", 2), ("near_slosh", "power near slosh Hz", 2),
    ("shaking_longest_s", "longest shaking s", 1), ("slosh_std_mm", "slosh std mm", 1),
    ("kept_s", "rhythm kept s", 1), ("imposed_kept_s", "found while imposed s", 1),
    ("peak_share_before", "peak share before", 2), ("hz_before", "Hz before", 2), ("hz_after", "Hz after", 2),
    ("pattern_change", "pattern change", 2),
]


def table(rows: list[dict], seeds: int) -> str:
    by = group(rows)
    lines = [f"Median over {seeds} seed(s), (min–max) where they differ. Second half of each run: the "
             "dominant frequency of the sensors, the share of their power in its peak, the share of L-bar "
             "snapshots led by a rotation.", "",
             "| scenario | time until motion s | dominant Hz | peak share | L-bar rotation | slack fraction "
             "| dislocations | trips (first at s) | scenario measures |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in ordered(by):
        group_rows = [r for r in by[name] if "error" not in r]
        if not group_rows:
            lines.append(f"| {name} | failed: {by[name][0]['error']} | | | | | | | |")
            continue
        col = lambda key, d=2: _stat([r.get(key) for r in group_rows], d)  # noqa: E731
        specific = "; ".join(f"{label} {col(key, d)}" for key, label, d in SPECIFIC if key in group_rows[0])
        lines.append(f"| {name} | {col('time_until_motion_s', 1)} | {col('dominant_hz')} | {col('peak_share')} "
                     f"| {col('rotation_share')} | {col('slack_fraction', 3)} "
                     f"| {sum(r['dislocations'] for r in group_rows)} | {trips(group_rows)} | {specific} |")
    return "\n".join(lines) + "\n"


def trips(rows: list[dict]) -> str:
    """How many seeds tripped a safety state, and the earliest time."""
    times = [r["trip_s"] for r in rows if r.get("trip_s") is not None]
    return f"{len(times)} ({min(times):.1f})" if times else "0"


def group(rows: list[dict]) -> dict[str, list[dict]]:
    by: dict[str, list[dict]] = {}
    for row in rows:
        by.setdefault(row["scenario"], []).append(row)
    for name in by:
        by[name].sort(key=lambda r: r["seed"])
    return by


def ordered(by: dict) -> list[str]:
    """Each scenario followed by its control."""
    names = []
    for name in sorted(by):
        if family_of(name) == name:
            names.append(name)
            control = load_scenario(name).control
            if control in by:
                names.append(control)
    return names + [n for n in sorted(by) if n not in names]


def _values(rows: list[dict], key: str) -> list[float]:
    return [r[key] for r in rows if "error" not in r and r.get(key) is not None]


def _apart(a: list[float], b: list[float], least: float) -> bool:
    """Two sets of seeds differ measurably: their ranges do not overlap and their medians differ by ``least``."""
    if len(a) < 2 or len(b) < 2:
        return False  # one seed cannot tell a difference from chance
    separated = min(a) > max(b) or min(b) > max(a)
    return separated and abs(statistics.median(a) - statistics.median(b)) >= least


def _word(hits: int, seeds: int) -> str:
    return "reproduced" if hits >= max(1, math.ceil(2 * seeds / 3)) else "partly" if hits else "not reproduced"


def verdicts(by: dict[str, list[dict]], seeds: int) -> list[tuple[str, str, str, str, str]]:
    """(scenario, claim, measure: run vs control, verdict, why) for every scenario with a control."""
    out = []
    for name in ordered(by):
        scenario = load_scenario(name)
        control = scenario.control
        if control is None or control not in by or family_of(name) != name:
            continue
        run, ctrl = [r for r in by[name] if "error" not in r], [r for r in by[control] if "error" not in r]
        load = scenario.physics(name).load
        if isinstance(load, Pendulum):
            hits = sum(r["long_locked_s"] >= LOCK_WINDOW_S for r in run)
            false = sum(r["long_locked_s"] > 0 for r in ctrl)
            verdict = _word(hits, seeds) if not false else "not reproduced (the control locks too)"
            out.append((name, "a mode locked to the pendulum (its frequency, a steady lag, a round orbit, "
                        "L-bar's rotation)", f"locked s {_stat(_values(run, 'long_locked_s'), 0)} vs "
                        f"{_stat(_values(ctrl, 'long_locked_s'), 0)}; Hz {_stat(_values(run, 'long_hz'))} vs "
                        f"{_stat(_values(ctrl, 'long_hz'))} (pendulum {run[0]['pendulum_hz']:.2f})", verdict,
                        f"{hits} of {len(run)} seeds locked for {LOCK_WINDOW_S:g} s"))
            if "short_locked_s" in run[0]:
                hits = sum(r["short_locked_s"] >= LOCK_WINDOW_S for r in run)
                out.append((name, "shortening the string moves the mode with the pendulum's frequency",
                            f"Hz after {_stat(_values(run, 'short_hz'))} (short string "
                            f"{run[0]['short_pendulum_hz']:.2f}); locked s {_stat(_values(run, 'short_locked_s'), 0)}",
                            _word(hits, seeds), f"{hits} of {len(run)} seeds locked at the short string's frequency"))
        elif isinstance(load, Bottle) and "changed_at" not in scenario.measure:
            shaking = sum(r["shaking_longest_s"] >= KEPT_S for r in run)
            control_hz = _values(ctrl, "dominant_hz")
            # two frequency bins (60 s windows) and 5 %: a 1 % shift of a fast chatter is no resonance
            hz = _apart(_values(run, "dominant_hz"), control_hz,
                        max(2 / 60, 0.05 * statistics.median(control_hz)) if control_hz else math.inf)
            life = _apart(_values(run, "shaking_longest_s"), _values(ctrl, "shaking_longest_s"), 10.0)
            verdict = ("not reproduced" if not shaking else "reproduced" if hz or life else "not reproduced")
            why = (f"no shaking mode of {KEPT_S:g} s in any seed" if not shaking else
                   "differs from the damped water" if hz or life else "no measurable difference from damped water")
            out.append((name, "the water shapes the shaking mode (frequency or lifetime)",
                        f"Hz {_stat(_values(run, 'dominant_hz'))} vs {_stat(_values(ctrl, 'dominant_hz'))}; "
                        f"longest shaking s {_stat(_values(run, 'shaking_longest_s'), 1)} vs "
                        f"{_stat(_values(ctrl, 'shaking_longest_s'), 1)}", verdict, why))
        elif "imposed_hz" in scenario.measure:
            kept = [handshake_kept(r["path"], c["path"], name) for r, c in zip(run, ctrl)]
            hits = sum(k >= KEPT_S and k > kc for k, kc, _ in kept)
            out.append((name, f"the imposed rhythm is kept for {KEPT_S:g} s after the release",
                        f"kept s {_stat([k for k, _, _ in kept], 1)} vs {_stat([kc for _, kc, _ in kept], 1)} "
                        f"(found in {_stat([w for _, _, w in kept], 1)} s of the last 15 s while imposed)",
                        _word(hits, seeds), f"{hits} of {len(kept)} seeds kept it longer than the free arm"))
            for r, c, (k, kc, w) in zip(run, ctrl, kept):
                r["kept_s"], c["kept_s"], r["imposed_kept_s"] = k, kc, w
        elif "changed_at" in scenario.measure:
            # The direction of the motion wanders in the control too: only a change beyond every
            # control seed counts (a paired difference of 3 seeds is within chance).
            change = [r["pattern_change"] for r in run]
            base = [c["pattern_change"] for c in ctrl]
            hits = sum(a >= max(base) + 0.1 for a in change)
            moded = sum(r["peak_share_before"] >= measures.DOMINANT_SHARE for r in run)
            claim = ("holding the post breaks the mode" if "post" in name else "a new mode after the release")
            out.append((name, claim, f"pattern change {_stat(change)} vs {_stat(base)}; a dominant mode before "
                        f"in {moded} of {len(run)} seeds", _word(hits, seeds),
                        f"{hits} of {len(run)} seeds changed by 0.1 more than any control seed"))
    return out


def verdict_table(rows: list[tuple[str, str, str, str, str]]) -> str:
    lines = ["| scenario | claim | run vs control | verdict | why |", "|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(lines) + "\n"


def with_settings(settings: list[str], out: Path, base: Path | None = None) -> Path | None:
    """``base`` (configs/sim.yaml by default) with KEY=VALUE settings (YAML values), written to
    OUT/config.yaml; None: configs/sim.yaml as it is."""
    if not settings and base is None:
        return None
    data = yaml.safe_load((base or REPO / "configs" / "sim.yaml").read_text())
    apply_settings(data, settings)
    path = out / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_all(jobs: list[tuple[str, int]], out: Path, config: Path | None, args: argparse.Namespace) -> list[dict]:
    """Every (scenario, seed) in worker processes, with a progress bar; one row each."""
    rows = []
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    with Progress(*columns) as progress, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        task = progress.add_task("scenarios x seeds", total=len(jobs))
        where = recording_process_for(args.jobs)
        futures = {pool.submit(run_one, n, s, out, config, args.reuse, args.duration, where): (n, s) for n, s in jobs}
        for future in as_completed(futures):
            row = future.result()
            rows.append(row)
            progress.console.print(f"{Path(row['scenario']).stem} seed {row['seed']}: "
                                   + (f"failed: {row['error']}" if "error" in row else f"{row['wall_s']:.0f} s"))
            progress.advance(task)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=usable_cpus())
    parser.add_argument("--scenarios", help="comma-separated (default: all in configs/scenarios); each "
                        "scenario's control is run with it")
    parser.add_argument("--config", type=Path, metavar="PATH", help="the arm and controller every run starts "
                        "from (default configs/sim.yaml; e.g. configs/sim-myoarm.yaml); --set changes it")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a controller setting for every run, e.g. dep.tau=100 (repeatable)")
    parser.add_argument("--out", default="experiments-out", help="recordings go here (not into git)")
    parser.add_argument("--duration", type=float, metavar="SECONDS",
                        help="run every scenario this long instead of its own duration (a soak)")
    parser.add_argument("--reuse", action="store_true",
                        help="measure the recordings already in --out again instead of running them (same --set)")
    parser.add_argument("--no-string-sweep", action="store_true",
                        help="skip the pendulum's string sweep (run with the pendulum by default)")
    parser.add_argument("--table", help="also write the table and the verdicts (markdown) to this file")
    parser.add_argument("--figures", metavar="DIR", help="an overview figure of seed 0 of each scenario: DIR/NAME.png")
    args = parser.parse_args(argv)
    names = args.scenarios.split(",") if args.scenarios else scenario_names()
    names += [c for c in (load_scenario(n).control for n in names) if c and c not in names]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config = with_settings(args.set, out, args.config)
    sweep = [] if args.no_string_sweep or "pendulum" not in names else string_sweep_files(out)
    jobs = [(n, s) for n in names + sweep for s in range(args.seeds)]
    started = time.monotonic()
    rows = run_all(jobs, out, config, args)
    swept = [r for r in rows if r["scenario"] in sweep]
    rows = [r for r in rows if r["scenario"] not in sweep]
    by = group(rows)
    found = verdicts(by, args.seeds)
    settings = ", ".join(args.set) or f"{args.config or 'configs/sim.yaml'} as it is"
    if args.config and args.set:
        settings = f"{args.config} with {settings}"
    took = ("measured again from their recordings" if args.reuse else
            f"{time.monotonic() - started:.0f} s on {usable_cpus()} core(s)")
    command = " ".join(["python tools/experiments.py", *(argv if argv is not None else sys.argv[1:])])
    text = (f"# The experiments: verdicts and measures\n\nGenerated by `{command}`. Controller: {settings}. "
            f"{len(jobs)} runs, {took}. How to read it: docs/experiments.md.\n\n"
            f"## Verdicts\n\n{verdict_table(found)}\n## Measures\n\n{table(rows, args.seeds)}")
    if swept:
        lines, verdict = sweep_table(swept)
        text += (f"\n## The pendulum's string sweep\n\nEach string length kept for {SWEEP_S:g} s, measured from "
                 f"10 s on like the pendulum. {verdict}\n\n{lines}")
    print(text)
    if args.table:
        Path(args.table).write_text(text)
    if args.figures:
        for row in sorted(rows, key=lambda r: r["scenario"]):
            if row["seed"] == 0 and "error" not in row and family_of(row["scenario"]) == row["scenario"]:
                analyze.overview(analyze.load(row["path"]), Path(args.figures) / f"{row['scenario']}.png",
                                 f"{row['scenario']} (seed 0)")
    return 0 if all("error" not in r for r in rows + swept) else 1


if __name__ == "__main__":
    sys.exit(main())
