"""``myod run``: the daemon. The composition root: the one place that wires the backend, Zenoh, the
recording and the status together as observers of the loop."""

from __future__ import annotations

import argparse
import time

from myod.cli.common import (
    EXIT_LINK_LOST, EXIT_NEVER_DROVE, EXIT_NO_KAPPA_C, EXIT_OK, log, print_summary, require_ready_to_drive, signals, start_robot,
    summary_figures, with_backend_name,
)


def run(args: argparse.Namespace) -> int:
    from myod.config import config_warnings

    config, snapshot, scenario = _run_config(args)
    require_ready_to_drive(config, "myod run")
    for warning in config_warnings(config):
        log.warning("%s", warning)
    signals.checkpoint()
    session = foxglove = None
    try:  # Zenoh and Foxglove before the robot is armed: a bad endpoint or a port in use is a config error
        session = _open_zenoh(config, args)
        foxglove = _open_foxglove(config, args)
        loop = start_robot(config, snapshot, args)
    except BaseException:
        if session is not None:
            session.close()
        if foxglove is not None:
            foxglove[1].stop()
        raise
    ramp = None if args.find_kappa is None else _ramp(loop, args)
    code, tracker = _drive(loop, config, session, args, foxglove, ramp)
    figures = summary_figures(loop, tracker)
    if ramp is not None:
        figures["find_kappa"] = {"kappa_c": ramp.kappa_c, "outcome": ramp.outcome or "not finished",
                                 "stairs": [[k, round(a, 5)] for k, a in zip(ramp.kappas, ramp.amplitudes)]}
    print_summary(figures)
    if ramp is not None and code == EXIT_OK:
        return _ramp_result(ramp, args)
    return code


def _ramp(loop, args):
    from myod.control.kappa_ramp import KappaRamp

    return KappaRamp(loop, args.ramp_plan)  # parsed with the config, before anything was armed


def _ramp_result(ramp, args) -> int:
    """What --find-kappa found, and where to keep it; exit EXIT_NO_KAPPA_C without a kappa_c."""
    if ramp.kappa_c is None:
        unfinished = f"stopped by {signals.signal_name} before an onset" if signals.stop else \
            "the run ended before the ramp did (raise --duration)"
        log.error("find-kappa: %s", ramp.outcome or unfinished)
        return EXIT_NO_KAPPA_C
    where = args.config or "the config"
    log.info("find-kappa: %s; keep it for the TUI: dep.kappa_c: %.3g in %s", ramp.outcome, ramp.kappa_c, where)
    return EXIT_OK


def _resumed_config(args: argparse.Namespace):
    """``--resume``: the snapshot, and the config given or else the recording's own (with ``--set``)."""
    from myod.config import ConfigError, apply_settings, load_config, parse_config, parse_yaml
    from myod.interfaces.record import read_attachments, read_snapshot

    try:
        snapshot = read_snapshot(args.resume, args.at, args.partial)
        recorded = read_attachments(args.resume, args.partial).get("config.yaml")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--resume: {exc}") from None
    if args.config is not None:
        return load_config(args.config, settings=args.set), snapshot
    if recorded is None:
        raise ConfigError(f"--resume: {args.resume} holds no config; give --config")
    data = parse_yaml(recorded, args.resume)
    if isinstance(data, dict):
        apply_settings(data, args.set)
    return parse_config(data, f"{args.resume} (config.yaml)"), snapshot


def _check_writable(path: str, option: str) -> None:
    """A file the run will write, checked before anything is armed: a ConfigError naming ``option`` (the
    recording is written by a process of its own, which would only find out once the run is under way)."""
    import os

    from myod.config import ConfigError

    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ConfigError(f"{option}: {path} is a directory")
    if not os.path.isdir(folder):
        raise ConfigError(f"{option}: cannot write {path}: there is no directory {folder}")
    if not os.access(folder, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ConfigError(f"{option}: cannot write {path}: permission denied")


def _run_config(args: argparse.Namespace):
    """The effective config of ``myod run``: file or recording, then the command line's overrides."""
    from myod.registry import backend_entry
    from myod.config import ConfigError, load_config, parse_config

    snapshot = None
    if args.resume:
        config, snapshot = _resumed_config(args)
    elif args.at is not None or args.controller_only or args.partial:
        raise ConfigError("--at, --controller-only and --partial: only with --resume")
    else:
        config = load_config(args.config, settings=args.set)
    if args.seed is not None:
        config = parse_config(dict(config.model_dump(), seed=args.seed), "--seed")
    if args.backend is not None:
        config = with_backend_name(config, args.backend)
    if args.zenoh_listen:
        data = config.model_dump()
        data["zenoh"]["listen"] = args.zenoh_listen
        config = parse_config(data, "--zenoh-listen")
    if args.foxglove or args.foxglove_port is not None:
        data = config.model_dump()
        data["foxglove"]["enabled"] = True
        if args.foxglove_port is not None:
            data["foxglove"]["port"] = args.foxglove_port
        config = parse_config(data, "--foxglove-port")
    scenario = None
    if args.scenario:
        from sim_backend.scenarios import apply_scenario, load_scenario

        config, scenario = apply_scenario(config, args.scenario), load_scenario(args.scenario)
    if args.can_log:
        if "can_log" not in backend_entry(config.backend.name).options.model_fields:
            raise ConfigError(f"--can-log: backend {config.backend.name!r} has no CAN bus")
        _check_writable(args.can_log, "--can-log")
        options = dict(config.backend.options, can_log=args.can_log)
        config = config.model_copy(update={"backend": config.backend.model_copy(update={"options": options})})
    if args.record:
        _check_writable(args.record, "--record")
    if args.find_kappa is not None:
        from myod.control.kappa_ramp import RampPlan

        try:
            args.ramp_plan = RampPlan.parse(args.find_kappa, args.find_kappa_dwell)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if args.duration is not None and not 0 < args.duration <= 1e7:
        raise ConfigError(f"--duration: must be > 0 and at most 1e7 s (got {args.duration})")
    if args.lockstep and args.duration is None and args.find_kappa is None:
        if scenario is None:
            raise ConfigError("--lockstep: needs --duration (a lockstep run goes as fast as it can)")
        args.duration = scenario.duration_s
    if snapshot is not None:  # untrusted input: refused before anything is armed
        from myod.control.snapshot import check_snapshot

        check_snapshot(snapshot, config)
    return config, snapshot, scenario


def _open_foxglove(config, args):
    if not config.foxglove.enabled:
        return None
    from myod.interfaces.foxglove_live import start_server

    return start_server(config.foxglove, config.robot)


def _open_zenoh(config, args):
    if not config.zenoh.enabled or args.no_zenoh:
        return None
    from myod.interfaces.zenoh_api import open_session

    return open_session(config.zenoh)  # ConfigError naming zenoh.listen / connect / config_file


class _Reporter:
    """An observer of ``myod run``'s loop (the ``myod.control.observer`` protocol; this module keeps its imports
    light): the status line or live table, the systemd status, and the status on SIGUSR1. In real time it
    runs on the telemetry thread, with the other observers that only tell."""

    def __init__(self, config, tracker, notifier, args, live) -> None:  # noqa: ANN001
        self.config, self.tracker, self.notifier, self.live = config, tracker, notifier, live
        self.lockstep = args.lockstep
        self.every_s = 0.25 if live is not None else 1.0
        self.next_report = time.monotonic() + self.every_s

    def on_cycle(self, cycle) -> None:  # noqa: ANN001 - a Cycle
        from myod.interfaces.status import status_line, status_table

        if signals.status_requested:
            signals.status_requested = False
            log.info("%s", status_line(self.tracker.snapshot()))
        now = time.monotonic()
        if now >= self.next_report:
            self.next_report = now + self.every_s
            self.notifier.status(f"{cycle.state}: {cycle.reason}")
            if self.live is not None:
                self.live.update(status_table(self.tracker.snapshot(), self.config.robot, self.config.backend.name))
            elif not self.lockstep:
                log.info("%s", status_line(self.tracker.snapshot()))

    def on_event(self, event) -> None:  # noqa: ANN001
        pass

    def stop(self) -> None:
        pass


class _WatchdogPing:
    """The systemd watchdog's ping, from the loop's own thread: a stalled loop stops it (telemetry may
    run on)."""

    def __init__(self, notifier) -> None:  # noqa: ANN001
        self.notifier = notifier

    def on_cycle(self, cycle) -> None:  # noqa: ANN001
        self.notifier.tick()

    def on_event(self, event) -> None:  # noqa: ANN001
        pass

    def stop(self) -> None:
        pass


def observers(loop, config, session, args, foxglove=None):
    """The run's observers: Zenoh (owning ``session`` from here on), Foxglove (owning ``foxglove``, the
    context and server of ``_open_foxglove``), the status and the recording, sharing one message builder
    so that each message is built once per cycle. In real time they run on the telemetry thread
    (``myod.interfaces.telemetry``), in lockstep on the loop's. Returns (the status tracker, the function
    that adds one more observer the same way)."""
    from myod.interfaces.messages import MessageBuilder
    from myod.interfaces.status import StatusTracker

    builder = MessageBuilder(loop)
    if getattr(args, "lockstep", False) or not config.process.telemetry_thread:
        add = loop.add_observer
    else:
        from myod.interfaces.telemetry import Telemetry

        telemetry = Telemetry(loop, builder)
        loop.add_observer(telemetry)
        add = telemetry.add
    if session is not None:
        from myod.interfaces.zenoh_api import ZenohInterface

        add(ZenohInterface(config, loop, session, builder))  # closes the session if it fails
    if foxglove is not None:
        from myod.interfaces.foxglove_live import FoxgloveLive

        add(FoxgloveLive(config, builder, *foxglove))
    tracker = StatusTracker(loop, loop.backend, builder)
    add(tracker)
    if args.record:
        add(_recorder(loop, config, args, builder))
    return tracker, add


def _recorder(loop, config, args, builder):  # noqa: ANN001, ANN202 - an Observer writing args.record
    """The recording's observer: written by a process of its own (``process.recording_process``; in
    lockstep only where a second CPU is there: on one it would only take turns with the loop), else in
    the daemon's process."""
    from myod.backend import SIM_EPOCH_S
    from myod.interfaces.record import LoopRecorder
    from myod.service.realtime import usable_cpus

    lockstep = getattr(args, "lockstep", False)
    epoch = SIM_EPOCH_S if lockstep else None  # lockstep: reproducible times
    wanted = config.process.recording_process
    in_process = wanted == "always" or (wanted == "lockstep" and lockstep and usable_cpus() > 1)
    replica = loop.backend.replica() if in_process else None
    if replica is None:
        return LoopRecorder(args.record, config, loop, builder, epoch)
    from myod.interfaces.record_process import RecordingProcess

    return RecordingProcess(args.record, config, loop, builder, replica, epoch)


def _drive(loop, config, session, args, foxglove=None, ramp=None):
    """Run the loop until stopped, ramp to the safe posture, close everything. Returns the exit code."""
    from rich.console import Console
    from rich.live import Live

    from myod.service.realtime import take_realtime
    from myod.service.sdnotify import Notifier
    from myod.interfaces.status import status_table

    tracker = None
    try:
        tracker, add_observer = observers(loop, config, session, args, foxglove)
        notifier = Notifier()
        loop.add_observer(_WatchdogPing(notifier))
        take_realtime(config.process.realtime_priority)
        console = Console(stderr=True)
        interactive = console.is_terminal and not args.lockstep
        log.info("running %s on backend %r at %g Hz%s", config.robot, config.backend.name, config.rate_hz,
                 " (lockstep)" if args.lockstep else "")

        def run_and_stop(live) -> None:  # noqa: ANN001
            add_observer(_Reporter(config, tracker, notifier, args, live))
            notifier.ready(f"RUNNING on {config.backend.name} at {config.rate_hz:g} Hz")
            stop = (lambda: signals.stop) if ramp is None else (lambda: signals.stop or ramp.done)
            loop.run(duration_s=args.duration, lockstep=args.lockstep, should_stop=stop,
                     on_cycle=None if ramp is None else ramp.on_cycle)
            notifier.stopping()
            if loop.link_lost:
                log.error("stopping: %s", loop.link_lost)
            elif signals.stop:
                log.info("stopping (%s): ramping to the safe posture", signals.signal_name)
            loop.shutdown(lockstep=args.lockstep)  # a second signal does not cut it short

        if interactive:
            with Live(status_table(tracker.snapshot(), config.robot, config.backend.name),
                      console=console, refresh_per_second=4) as live:
                run_and_stop(live)
        else:
            run_and_stop(None)
    finally:
        loop.requests.close("the daemon has stopped")
        try:
            loop.stop_observers()  # Zenoh's liveliness token goes with it; the recording is closed
        finally:
            loop.backend.close()  # boards: disarm, hold the posture
    if signals.stop:
        log.info("stopped by %s", signals.signal_name)
    if loop.link_lost:
        return EXIT_LINK_LOST, tracker
    if loop.stats.controlled_steps == 0 and loop.stats.steps and not signals.stop:
        log.error("the run never drove the robot: %s (%s)", loop.supervisor.state.value, loop.supervisor.reason)
        return EXIT_NEVER_DROVE, tracker
    return EXIT_OK, tracker
