"""The commands that work on the robot itself, through the loop and watchdog: guard, jog, check-wiring,
calibrate, scan, dbc."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from myod.cli.common import (EXIT_CONFIG, EXIT_LINK_LOST, EXIT_NO_ROBOT, EXIT_OK, log, operator_tool, print_summary,
                             require_ready_to_drive, signals)


def guard(args: argparse.Namespace) -> int:
    from drivers.guard import guard_for
    from myod.config import ConfigError, load_config
    from myod.service.sdnotify import Notifier

    if not 5.0 <= args.silence_ms <= 1000.0:
        raise ConfigError(f"--silence-ms: between 5 and 1000 (got {args.silence_ms:g})")
    config = load_config(args.config)
    with signals.interruptible():
        guard = guard_for(config, silence_s=args.silence_ms / 1000.0)
    signals.running = True
    notifier = Notifier()
    notifier.ready(f"guarding {len(config.muscles)} motors: duty 0 after {args.silence_ms:g} ms of silence")
    start = time.monotonic()
    log.info("guarding %d motors on %s: duty 0 after %g ms without the daemon's heartbeat or a command",
             len(config.muscles), ", ".join(bus.transport.channel_name for bus in guard.buses), args.silence_ms)
    try:
        guard.run(lambda: signals.stop or (args.duration is not None and time.monotonic() - start > args.duration),
                  tick=notifier.tick)
    finally:
        guard.close()
    print_summary({"took_over": guard.episodes, "zero_frames_sent": guard.zero_frames,
                   "foreign_commands": sum(bus.foreign for bus in guard.buses), "link_lost": guard.lost})
    return EXIT_LINK_LOST if guard.lost else EXIT_OK


def jog(args: argparse.Namespace) -> int:
    """One tendon moved by hand: the loop of ``myod run`` with a jog in place of DEP (``myod.control.jog``)."""
    from myod.config import ConfigError, config_warnings, load_config
    from myod.control.jog import jog_goal

    config = load_config(args.config)
    connected = [m.name for m in config.muscles if m.connected]
    if args.muscle not in connected:
        raise ConfigError(f"jog: {args.muscle!r} is not a connected muscle; one of {', '.join(connected)}")
    try:
        goal = jog_goal(args.by, args.to)
    except ValueError as exc:
        raise ConfigError(f"jog: {exc}") from None
    if not 0.01 <= args.speed <= 5.0 or not 0 <= args.hold <= 600:
        raise ConfigError("jog: --speed 0.01 .. 5 l units/s, --hold 0 .. 600 s")
    for warning in config_warnings(config):
        log.warning("%s", warning)
    require_ready_to_drive(config, "myod jog")
    with operator_tool(config, args.lockstep, "the jog has ended") as loop:
        return _jog_on(loop, config, args, connected, goal)


def _jog_on(loop, config, args, connected: list[str], goal: float) -> int:
    from myod.control.jog import Jog

    jog = loop.source = Jog(connected, args.muscle, goal, args.speed, config.period_s)
    k = config.muscle_names.index(args.muscle)
    alpha = config.sensors.alpha

    def show(cycle) -> None:  # noqa: ANN001 - a Cycle, ten lines a second
        if cycle.index % max(1, round(config.rate_hz / 10)):
            return
        m, setpoint = cycle.measurement, cycle.command.setpoint[k]
        held = abs(setpoint - jog.target[jog.index]) > 0.02 and loop.supervisor.controlling
        print(f"t {m.time:6.2f} s  {args.muscle} l {m.l[k]:+.3f} (set {setpoint:+.3f})  "
              f"s {m.s[k]:+.3f}  tension {100 * (m.s[k] + alpha) / alpha:4.0f} % of pretension  "
              f"{loop.supervisor.state.value}" + ("  held back by the watchdog" if held else ""), flush=True)

    arrived_at = [None]

    def done() -> bool:
        if jog.arrived and arrived_at[0] is None:
            arrived_at[0] = loop.stats.robot_time_s
        return signals.stop or (arrived_at[0] is not None and loop.stats.robot_time_s - arrived_at[0] >= args.hold) \
            or loop.supervisor.ramping_home
    loop.run(lockstep=args.lockstep, should_stop=done, on_cycle=show)
    loop.shutdown(lockstep=args.lockstep, on_cycle=show)
    return EXIT_LINK_LOST if loop.link_lost else EXIT_OK


def check_wiring(args: argparse.Namespace) -> int:
    """Motor-board profile: each motor's signs and spring zero measured open-loop, the arm on its stand
    (``myod.bringup.signs``); then, the arm free, every tendon jogged and the springs' answer compared with
    the virtual arm's (``myod.bringup.wiring``: swapped IDs or cables, dead sensors)."""
    from myod.bringup.wiring import diagnose
    from myod.config import ConfigError, load_config

    config = load_config(args.config)
    chosen = _chosen_muscles(config, args.muscles)
    probing = _motor_board_options(config) is not None and args.only != "jogs"
    if not 100 <= args.probe_duty <= 2000 or not (args.probe_travel is None or 0.002 <= args.probe_travel <= 0.1):
        raise ConfigError("--probe-duty: 100 to 2000 (of 4000); --probe-travel: 0.002 to 0.1 m")
    if _motor_board_options(config) is None and (args.write or args.only or args.stand_until is not None):
        raise ConfigError("--write, --only, --stand-until: only for the Myorobotics motor boards (profile "
                          "motor-board); myod's own boards keep their signs in their firmware")
    if args.write and not probing:
        raise ConfigError("--write: writes what the probe of the signs measured; not with --only jogs")
    if not probing:  # the jogs close the loop: on motor boards only with the signs stated
        require_ready_to_drive(config, "myod check-wiring --only jogs")
    signs_only = args.only == "signs"
    expected = None if signs_only else _model_responses(config)
    if probing and args.stand_until is None:
        _ask("Put the arm on its stand (held in its neutral posture), then press Enter", "check-wiring")
    wiring, measured, blocked = {}, {}, None
    with operator_tool(config, args.lockstep, "the wiring check has ended", summary=False) as loop:
        if args.stand_until is not None and not loop.backend.supports_lockstep:
            raise ConfigError("--stand-until: only for the virtual arm in this process, whose clock is the loop's; "
                              "with boards on a bus, answer the prompts (myod sim: SIGUSR1 takes the arm off)")
        if probing:
            wiring = _probe_signs(loop, config, chosen, args)
            # No loop is closed on a motor whose signs are not known: the boards are left at duty 0 (held).
            blocked = "--only signs" if signs_only else _unknown_signs(loop, config, wiring)
            if blocked is None:
                blocked = _released(loop, args)
            if blocked and not signs_only:
                print(f"not jogged: {blocked}", file=sys.stderr)
        if expected is not None and not signals.stop and loop.link_lost is None and not blocked:
            log.info("the robot's answer to each jog")
            from myod.bringup.wiring import responses

            measured = responses(loop, lockstep=args.lockstep, should_stop=lambda: signals.stop)
        if not (probing and blocked):
            loop.shutdown(lockstep=args.lockstep)
    findings = _sign_findings(config, wiring, written=bool(args.write))
    if expected is not None:
        findings += diagnose(measured, expected, loop._connected_idx)
    for finding in findings:
        print(finding)
    if args.write and wiring:
        _write_wiring(args, config, wiring)
    if signals.stop:
        print(f"stopped by {signals.signal_name}: not every muscle was checked", file=sys.stderr)
        return EXIT_OK
    if not findings:
        print(f"wiring ok: each of the {len(chosen) if signs_only else len(expected)} muscles answered "
              + ("as the config says" if signs_only else "as its model does"))
    return EXIT_NO_ROBOT if findings else EXIT_OK


def _chosen_muscles(config, muscles: str | None) -> list[str]:  # noqa: ANN001
    """``--muscles`` (comma-separated) among the connected muscles; all connected ones if not given."""
    from myod.config import ConfigError

    connected = [m.name for m in config.muscles if m.connected]
    chosen = connected if not muscles else [n.strip() for n in muscles.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in connected]
    if unknown or not chosen:
        raise ConfigError(f"--muscles: not connected muscles: {', '.join(unknown) or '(none given)'}; "
                          f"one or more of {', '.join(connected)}")
    return chosen


def _motor_board_options(config):  # noqa: ANN001
    """The config's motor-board options (the Myorobotics boards' profile, real or emulated), else None."""
    options = config.backend_options()
    if config.backend.name == "sim-motor" or getattr(options, "profile", None) == "motor-board":
        from drivers.motorboard import MotorBoardOptions

        return options.motor_board or MotorBoardOptions()
    return None


def _model_responses(config) -> dict:  # noqa: ANN001
    """The virtual arm's answer to each jog (the model of this arm, lockstep, in this process)."""
    from myod.config import parse_config
    from myod.control.loop import ControlLoop
    from myod.bringup.wiring import responses
    from myod.registry import create_backend

    model_data = config.model_dump()
    model_data["backend"] = {"name": "sim", "options": {}}
    model_backend = create_backend(parse_config(model_data, "the model of this arm"))
    try:
        log.info("the virtual arm's answer to each jog (the model)")
        return responses(ControlLoop(parse_config(model_data, "the model of this arm"), model_backend),
                         lockstep=True, should_stop=lambda: signals.stop)
    finally:
        model_backend.close()


def _probe_signs(loop, config, chosen: list[str], args) -> dict:  # noqa: ANN001
    """Each chosen motor pushed both ways, open loop; the backend then sees every motor found as it counts."""
    from myod.bringup.signs import OpenLoop, ProbeLimits, probe
    from myod.config import WIRING_TABLES, spring_max_of

    backend, mechanics = loop.backend, loop.backend.mechanics
    if not hasattr(backend, "write_duty"):
        from myod.config import ConfigError

        raise ConfigError(f"check-wiring: backend {config.backend.name!r} offers no open-loop probe")

    def limits_of(name: str) -> ProbeLimits:
        muscle = config.muscles[config.muscle_names.index(name)]
        return ProbeLimits.for_muscle(config, spring_max_of(config, muscle), mechanics.spring_m_per_tick,
                                      duty=args.probe_duty, travel_m=args.probe_travel)
    print("the arm on its stand: each motor pushed both ways, open loop, to find its signs and spring zero",
          flush=True)
    found = probe(OpenLoop(backend, config.period_s, args.lockstep, lambda: signals.stop), config, chosen,
                  limits_of, mechanics.m_per_count, mechanics.spring_m_per_tick,
                  report=lambda text: print(text, flush=True))
    measured = {name: w.as_config() for name, w in found.items() if w.problem is None}
    tables = {table: dict(getattr(backend.options, table)) | {n: w[table] for n, w in measured.items()}
              for table in WIRING_TABLES}
    backend.rewire(backend.options.model_copy(update=tables))
    return found


def _unknown_signs(loop, config, found: dict) -> str | None:  # noqa: ANN001
    """Why no loop may be closed after the probe (None: it may): it was stopped, a motor's signs were not
    found, or (on a real robot) a motor not probed has none in the config either."""
    from drivers.motorboard import unmeasured_wiring
    from myod.registry import backend_entry

    if signals.stop or loop.link_lost is not None:
        return "stopped" if signals.stop else loop.link_lost
    missing = [name for name, w in found.items() if w.problem]
    if missing:
        return f"the signs of {', '.join(missing)} were not found (see above); the motors are held at duty 0"
    unstated = unmeasured_wiring(config, loop.backend.options) if backend_entry(config.backend.name).drives_hardware \
        else []
    if unstated:
        return (f"the signs of {', '.join(unstated)} are neither measured now nor in the config (probe them too: "
                "--muscles)")
    return None


def _released(loop, args) -> str | None:  # noqa: ANN001
    """Hold every tendon (l = 0) until the arm is off its stand: the virtual arm's ``--stand-until``, or
    the operator's Enter. None when released, else why not."""
    from myod.control.jog import Jog

    names = [m.name for m in loop.config.muscles if m.connected]

    def hold(seconds: float) -> bool:
        loop.source = Jog(names, names[0], 0.0, 1.0, loop.period_s)
        loop.run(duration_s=seconds, lockstep=args.lockstep, should_stop=lambda: signals.stop)
        loop.source = None
        return not (signals.stop or loop.supervisor.ramping_home or loop.link_lost is not None)

    wait = (_timer(args.stand_until, "--stand-until", "the probe", lambda: loop.stats.robot_time_s)
            if args.stand_until is not None else _enter("Take the arm off its stand, then press Enter"))
    problem = wait(hold)
    if problem is None and (signals.stop or loop.supervisor.ramping_home or loop.link_lost is not None):
        problem = "stopped" if signals.stop else (loop.link_lost or loop.supervisor.reason)
    return problem


def _sign_findings(config, found: dict, written: bool) -> list[str]:  # noqa: ANN001
    """What the probe found that the config does not say (or could not find)."""
    from myod.config import WIRING_TABLES

    board, unset = _motor_board_options(config), {"spring_offset_ticks": 0}
    findings = [f"{name}: signs not found: {w.problem}" for name, w in found.items() if w.problem]
    for name, w in found.items():
        if w.problem or written:
            continue
        configured = {table: getattr(board, table).get(name, unset.get(table, 1)) for table in WIRING_TABLES}
        wrong = [f"{table} {configured[table]:+d} in the config, measured {value:+d}"
                 for table, value in w.as_config().items() if configured[table] != value]
        if wrong:
            findings.append(f"{name}: {'; '.join(wrong)} (--write FILE writes what was measured)")
    return findings


def _write_wiring(args, config, found: dict) -> None:  # noqa: ANN001
    """The wiring file: entries of muscles not probed now are kept; a header says how it was made."""
    from pathlib import Path

    from myod.config import read_wiring_file

    target = Path(args.write)
    missing = [name for name, w in found.items() if w.problem]
    if missing:
        print(f"{target} not written: the signs of {', '.join(missing)} were not found", file=sys.stderr)
        return
    entries = {n: w.model_dump() for n, w in read_wiring_file(target).items()} if target.exists() else {}
    entries.update({name: w.as_config() for name, w in found.items()})
    header = ["# Motor-board profile, measured open loop with the arm on its stand: direction +1 where a positive duty",
              "# lengthens the tendon; encoder_sign +1 where the encoder counts up under it; spring_sign +1 where the",
              "# spring's count rises as it is compressed; spring_offset_ticks: its count with the tendon slack."]
    _write_per_muscle(target, "myod check-wiring", args.config, header, config, entries, read_wiring_file,
                      lambda e: ", ".join(f"{key}: {value}" for key, value in e.items()))
    print(f"wrote {target} ({len(found)} motors probed now, {len(entries)} in the file)")
    _say_how_to_use(args.config, "wiring_file", config.wiring_file, target,
                    "and remove the muscles from motor_board.direction, encoder_sign, spring_sign, spring_offset_ticks")


def _write_per_muscle(target, tool: str, config_path: str, header: list[str], config, entries: dict,  # noqa: ANN001
                      read_back, row) -> None:  # noqa: ANN001
    """A machine-written per-muscle file (calibration, wiring): when, by what, from which config, then one
    flow-style line per muscle, the config's first; read back before it counts as written."""
    from datetime import datetime, timezone

    lines = [f"# {tool}, {datetime.now(timezone.utc).isoformat(timespec='seconds')}, from {config_path}", *header,
             "muscles:"]
    for name in [m.name for m in config.muscles if m.name in entries] + [n for n in entries if
                                                                        n not in config.muscle_names]:
        lines.append(f"  {name}: {{{row(entries[name])}}}")
    target.write_text("\n".join(lines) + "\n")
    read_back(target)


def _say_how_to_use(config_path: str, key: str, configured: str | None, target, then: str) -> None:  # noqa: ANN001
    """The line that tells how to point the config at the file just written, unless it already is."""
    from pathlib import Path

    path = Path(config_path)
    if configured is None or (path.parent / configured).resolve() != target.resolve():
        print(f"to use it, add to {path}:  {key}: {os.path.relpath(target.resolve(), path.parent.resolve())}"
              f"  ({then})")


def calibrate(args: argparse.Namespace) -> int:
    """``myod.bringup.calibrate`` on the robot brought up with wide provisional ranges; a before/after table, the
    file written only when every chosen muscle was measured."""
    from myod.bringup.calibrate import Calibrator, Limits, provisional
    from myod.config import ConfigError, load_config

    config = load_config(args.config, calibration_may_be_missing=True)
    chosen = _chosen_muscles(config, args.muscles)
    if not 0.002 <= args.travel <= 0.2:
        raise ConfigError(f"--travel: 0.002 to 0.2 m (got {args.travel:g})")
    if args.guided_until is not None and args.ranges != "guided":
        raise ConfigError("--guided-until: only with --ranges guided")
    require_ready_to_drive(config, "myod calibrate")
    if args.stand_until is None:
        _ask("Put the arm on its stand (held in its neutral posture, hanging), then press Enter", "calibrate")
    with operator_tool(provisional(config, args.travel), args.lockstep, "the calibration has ended",
                        summary=False) as loop:
        timed = "--stand-until" if args.stand_until is not None else "--guided-until"
        if (args.stand_until, args.guided_until) != (None, None) and not loop.backend.supports_lockstep:
            raise ConfigError(f"{timed}: only for the virtual arm in this process, whose clock is the loop's; "
                              "with boards on a bus, answer the prompts (myod sim: SIGUSR1 takes the arm off)")
        if args.stand_until is not None and loop.stats.robot_time_s >= args.stand_until:
            raise ConfigError(f"--stand-until: robot time is already {loop.stats.robot_time_s:.1f} s")
        calibrator = Calibrator(loop, Limits.from_config(config, args.travel), chosen, lockstep=args.lockstep,
                                should_stop=lambda: signals.stop, report=lambda text: print(text, flush=True))
        problem = calibrator.run(*_calibration_waits(args, calibrator))
        loop.shutdown(lockstep=args.lockstep)
    found = calibrator.calibration_of(config)
    _calibration_table(config, found, calibrator)
    if problem:
        print(f"calibration incomplete ({problem}): {args.write} not written", file=sys.stderr)
    else:
        _write_calibration(args.write, config, found, calibrator, args)
    print_summary({"complete": problem is None, **calibrator.measurements_mm()})
    if problem:
        return EXIT_LINK_LOST if loop.link_lost else 1
    return EXIT_OK


def _calibration_waits(args: argparse.Namespace, calibrator):  # noqa: ANN001
    """How each phase of ``myod calibrate`` waits: for the virtual arm's timers (``--stand-until``,
    ``--guided-until``), or for the operator's Enter."""
    def robot_time() -> float:
        return calibrator.loop.stats.robot_time_s
    release = (_timer(args.stand_until, "--stand-until", "the zeros", robot_time) if args.stand_until is not None
               else _enter("Take the arm off its stand, then press Enter"))
    if args.ranges == "alone":
        return release, None
    guided = (_timer(args.guided_until, "--guided-until", "the zeros and the rest", robot_time)
              if args.guided_until is not None else
              _enter("Move the arm slowly through the range it will work in (raise it in every direction, bend "
                     "the elbow), back to hanging, then press Enter"))
    return release, guided


def _timer(until: float, flag: str, what: str, robot_time):  # noqa: ANN001
    """Step the present phase until robot time ``until`` (the virtual arm's stand_s, or its hand's end)."""
    def wait(step) -> str | None:  # noqa: ANN001
        now = robot_time()
        if now >= until:
            return f"{what} took until robot time {now:.1f} s, past {flag} {until:g}: not trusted"
        step(until - now)
        return None
    return wait


def _enter(prompt: str):
    """Step the present phase until the operator presses Enter."""
    def wait(step) -> str | None:  # noqa: ANN001
        import threading

        answer: list[str] = []
        print(prompt, end=": ", flush=True)
        reader = threading.Thread(target=lambda: answer.append(sys.stdin.readline()), daemon=True)
        reader.start()
        while reader.is_alive() and step(0.5):
            pass
        print(flush=True)
        return "standard input closed before the operator answered" if answer == [""] else None
    return wait


def _ask(prompt: str, command: str) -> None:
    """A question answered with Enter; standard input closed is no answer."""
    print(prompt, end=": ", flush=True)
    with signals.interruptible():
        answer = sys.stdin.readline()
    if not answer:
        from myod.config import ConfigError

        raise ConfigError(f"{command}: standard input is closed, so nobody can confirm the stand; for the virtual "
                          "arm in this process use --stand-until")


def _calibration_table(config, found: dict, calibrator) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="calibration (mm): before -> after")
    for column in ("muscle", "zero before", "zero after", "half range before", "half range after", "pays out",
                   "shortens", "notes"):
        table.add_column(column, justify="left" if column in ("muscle", "notes") else "right")
    for muscle in config.muscles:
        result = calibrator.results.get(muscle.name)
        if result is None:
            continue
        c, new = muscle.calibration, found.get(muscle.name)

        def mm(value) -> str:  # noqa: ANN001
            return "-" if value is None else f"{1000 * value:+.2f}"
        table.add_row(muscle.name,
                      mm(None if c is None else 0.5 * (c.length_min_m + c.length_max_m)),
                      mm(result.zero_m if new else None),
                      mm(None if c is None else 0.5 * (c.length_max_m - c.length_min_m)),
                      mm(None if new is None else 0.5 * (new["length_max_m"] - new["length_min_m"])),
                      mm(result.reach_out_m if new else None), mm(result.reach_in_m if new else None),
                      "; ".join(result.notes))
    Console(width=140).print(table)


def _write_calibration(path: str, config, found: dict, calibrator, args) -> None:
    """The calibration file: entries of muscles not calibrated now are kept; a header says how it was made."""
    from pathlib import Path

    from myod.config import read_calibration_file

    target = Path(path)
    entries = {name: c.model_dump() for name, c in read_calibration_file(target).items()} if target.exists() else {}
    entries.update(found)
    limits = calibrator.limits
    reaches = (f"the reaches to the release level (s = {limits.low_s:+.3f}) and to s = {limits.high_s:+.3f}"
               if args.ranges == "alone" else "how far the motor went either side of its zero, the tendon following "
               "at pretension,\n# while the arm was moved through its working range (--ranges guided);")
    header = ["# zero: where the spring showed pretension with the arm on its stand; half range: the smaller of",
              f"# {reaches} at most {1000 * limits.travel_m:g} mm, at least {1000 * limits.min_half_range_m:g} mm.",
              "# spring_max_m is the spring's full scale from its data sheet (kept as configured)."]
    _write_per_muscle(target, "myod calibrate", args.config, header, config, entries, read_calibration_file,
                      lambda e: f"length_min_m: {e['length_min_m']:.6f}, length_max_m: {e['length_max_m']:.6f}, "
                                f"spring_max_m: {e['spring_max_m']}")
    print(f"wrote {target} ({len(found)} muscles calibrated now, {len(entries)} in the file)")
    _say_how_to_use(args.config, "calibration_file", config.calibration_file, target,
                    "its entries take the place of the muscles' own calibration: entries")


def scan(args: argparse.Namespace) -> int:
    from drivers.scan import scan
    from myod.config import ConfigError, load_config

    if not 1.2 <= args.listen <= 60:
        raise ConfigError(f"--listen: 1.2 to 60 s (got {args.listen:g}); heartbeats come once a second")
    config = load_config(args.config)
    with signals.interruptible():
        report = scan(config, args.listen)
    print(json.dumps(report.as_dict()) if args.json else "\n".join(report.lines()))
    if report.missing:
        print(f"missing: {', '.join(report.missing)}", file=sys.stderr)
        return EXIT_NO_ROBOT
    if report.over_budget:
        print(f"over the bus load budget: {', '.join(report.over_budget)}: split the motors over more buses "
              "(backend.options.extra_buses)", file=sys.stderr)
        return EXIT_CONFIG
    return EXIT_OK


def dbc(args: argparse.Namespace) -> int:
    from drivers.motorboard import MotorBoardOptions, motor_board_dbc, motor_ids
    from drivers.protocol import DBC_PATH
    from myod.config import load_config

    config = load_config(args.config)
    options = config.backend_options()
    if getattr(options, "motor_board", None) is not None or getattr(options, "profile", None) == "motor-board":
        board = options.motor_board or MotorBoardOptions()
        text = motor_board_dbc(config.muscle_names, motor_ids(config, board), board.heartbeat_id)
    else:
        text = DBC_PATH.read_text()  # myod's own protocol: one DBC for every config
    if args.out:
        with open(args.out, "w") as out:
            out.write(text)
    else:
        sys.stdout.write(text)
    return 0
