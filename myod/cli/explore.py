"""``myod explore``: sweep kappa (and tau) on a simulated arm in lockstep over seeds and map what it does;
kappa_c, the critical gain where self-excitation starts, per seed and across them (docs/explore.md).

Each point is a lockstep run in a worker process: the loop and backend as ``myod run`` builds them, with
no observer but a callback that keeps x, s and the state; measured by ``myod.analysis.explore``.
"""

from __future__ import annotations

import argparse
import json
import logging
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from myod.cli.common import EXIT_OK, log, signals, with_backend_name
from myod.service.realtime import usable_cpus

MAX_POINTS = 2000  # runs in one sweep: a typo in a range must not start a week of work


def run_point(data: dict, kappa: float, tau: float, seed: int, duration_s: float) -> dict:
    """One lockstep run of the config ``data`` (a validated config's dump) at one setting."""
    from myod.analysis.explore import behaviour
    from myod.config import parse_config
    from myod.control.loop import ControlLoop
    from myod.registry import create_backend

    config = parse_config(dict(data, seed=seed, dep=dict(data["dep"], kappa=kappa, tau=tau)), "myod explore")
    backend = create_backend(config)
    xs, ss, states = [], [], []
    try:
        loop = ControlLoop(config, backend)
        keep = np.flatnonzero(loop.connected)

        def collect(cycle) -> None:  # noqa: ANN001 - a Cycle
            xs.append(cycle.measurement.x[keep])
            ss.append(cycle.measurement.s[keep])
            states.append(cycle.state)

        loop.run(duration_s=duration_s, lockstep=True, on_cycle=collect)
        truth = backend.ground_truth()
        reflexes = loop.watchdog.reflex_count
        loop.shutdown(lockstep=True)
    finally:
        backend.close()
    row = behaviour(np.array(xs), np.array(ss), states, config.rate_hz, config.sensors.alpha,
                    None if truth is None else truth.get("dislocations"))
    return {"kappa": kappa, "tau": tau, "seed": seed, "reflexes": reflexes, **row.as_dict()}


def grid(text: str, name: str) -> list[float]:
    """The values of one swept parameter: comma-separated values or START:STOP:STEP ranges (STOP
    included), e.g. ``0.01:0.1:0.01,0.15:0.6:0.05`` (fine near kappa_c, coarse above) or ``40,100``."""
    from myod.config import ConfigError

    values: list[float] = []
    try:
        for part in text.split(","):
            if ":" not in part:
                values.append(float(part))
                continue
            start, stop, step = (float(v) for v in part.split(":"))
            if not step > 0 or not stop >= start:
                raise ValueError(f"{part!r}: START:STOP:STEP needs STEP > 0 and STOP >= START")
            if (stop - start) / step + 1 > MAX_POINTS:  # before the array is made
                raise ValueError(f"{part!r}: more than {MAX_POINTS} values")
            values += list(np.round(np.arange(start, stop + step / 2, step), 10))
    except ValueError as exc:
        raise ConfigError(f"--{name} {text!r}: {exc} (e.g. 0.01:0.1:0.01,0.15:0.6:0.05 or 40,100)") from None
    if not all(np.isfinite(values)):
        raise ConfigError(f"--{name} {text!r}: not a finite number")
    return sorted({float(v) for v in values})


def _base_config(args: argparse.Namespace):
    """The config every point starts from, judged once here (a bad key is one error, not one per run)."""
    from myod.config import ConfigError, load_config
    from myod.control import params
    from myod.registry import backend_entry

    config = load_config(args.config, settings=args.set)
    if args.backend is not None:
        config = with_backend_name(config, args.backend)
    if args.scenario:
        from sim_backend.scenarios import apply_scenario

        config = apply_scenario(config, args.scenario)
    if not backend_entry(config.backend.name).simulates:
        raise ConfigError(f"backend.name: {config.backend.name!r} runs in real time only; myod explore needs a "
                          "simulator (--backend sim); on the robot use myod run --find-kappa")
    for name, values in (("kappa", args.kappas), ("tau", args.taus)):
        for value in values:
            try:
                params.validate({name: value})
            except params.ParamError as exc:
                raise ConfigError(f"--{name}: {exc}") from None
    return config


def _sweep(data: dict, jobs: list[tuple[float, float, int]], duration_s: float, workers: int) -> list[dict] | None:
    """Every job's row, or None when a stop signal came (the runs under way finish, no new one starts)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    rows: list[dict] = []
    with ProcessPoolExecutor(workers, initializer=_quiet_worker) as pool, \
            Progress(TextColumn("explore"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                     transient=True) as progress:
        task = progress.add_task("runs", total=len(jobs))
        pending = {pool.submit(run_point, data, kappa, tau, seed, duration_s) for kappa, tau, seed in jobs}
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            for future in done:
                rows.append(future.result())
                progress.advance(task)
            if signals.stop:
                pool.shutdown(wait=True, cancel_futures=True)
                log.warning("explore: stopped by %s after %d of %d runs; nothing written", signals.signal_name,
                            len(rows), len(jobs))
                return None
    return sorted(rows, key=lambda r: (r["tau"], r["seed"], r["kappa"]))


def _quiet_worker() -> None:
    """Workers log warnings and errors only: a sweep's reflexes are counted, not printed."""
    logging.getLogger("myod").setLevel(logging.WARNING)


def explore(args: argparse.Namespace) -> int:
    from myod.analysis.explore import figure, summarise
    from myod.config import ConfigError

    args.kappas, args.taus = grid(args.kappa, "kappa"), grid(args.tau, "tau")
    config = _base_config(args)
    if not 0 < args.duration <= 3600 or args.seeds < 1 or (args.jobs is not None and args.jobs < 1):
        raise ConfigError("--duration: more than 0 and at most 3600 s; --seeds and --jobs: at least 1")
    jobs = [(k, t, s) for t in args.taus for s in range(args.seeds) for k in args.kappas]
    if len(jobs) > MAX_POINTS:
        raise ConfigError(f"{len(jobs)} runs: more than {MAX_POINTS}; sweep fewer kappas, taus or seeds")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    workers = args.jobs or usable_cpus()
    log.info("exploring %s: %d kappas x %d taus x %d seeds, %g s each, %d at a time", config.backend.name,
             len(args.kappas), len(args.taus), args.seeds, args.duration, workers)
    rows = _sweep(config.model_dump(), jobs, args.duration, workers)
    if rows is None:
        return EXIT_OK
    report = summarise(rows, duration_s=args.duration, backend=config.backend.name, scenario=args.scenario)
    (out / "explore.json").write_text(json.dumps(report, indent=1) + "\n")
    figure(report, out / "explore.png")
    for line in report_lines(report):
        print(line)
    print(f"wrote {out / 'explore.json'} and {out / 'explore.png'}")
    return EXIT_OK


def report_lines(report: dict) -> list[str]:
    """What a user reads at the end: per tau, kappa_c across seeds and the calm range."""
    lines = []
    for entry in report["by_tau"]:
        found = [v for v in entry["kappa_c_per_seed"] if v is not None]
        if not found:
            lines.append(f"tau {entry['tau']:g}: no onset of self-excitation found in the sweep (see the table)")
            continue
        calm = entry["calm_range"]
        lines.append(f"tau {entry['tau']:g}: kappa_c {entry['kappa_c']:.3g} (seeds {min(found):.3g}-{max(found):.3g}, "
                     f"spread {100 * entry['kappa_c_spread']:.0f} %; found in {len(found)} of "
                     f"{len(entry['kappa_c_per_seed'])} seeds); calm from kappa_c up to "
                     f"{'-' if calm is None else f'{calm[1]:.3g}'}")
    return lines
