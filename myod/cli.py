"""``myod``: the command line. ``myod run`` drives the robot (by default the virtual arm) with DEP.

Exit codes of ``myod run``: 0 stopped as asked (a signal, the end of ``--duration``); 1 the robot did not
answer at start-up; 2 a configuration error (nothing was armed); 3 the robot link was lost mid-run.

Only a few standard modules are imported here at first: the signal handlers are in place before the
heavy imports (numpy, mujoco, zenoh), so a Ctrl-C at any moment after the interpreter has loaded this
module ends quietly. (Before that, in the first few tens of milliseconds, it is CPython's own.)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import time

log = logging.getLogger("myod")
EXIT_OK, EXIT_NO_ROBOT, EXIT_CONFIG, EXIT_LINK_LOST = 0, 1, 2, 3


def _parser() -> argparse.ArgumentParser:
    from myod.config import DEFAULT_CONFIG

    parser = argparse.ArgumentParser(prog="myod", description="Self-organised DEP control for tendon-driven robots.")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"],
                        help="(before the command) default: %(default)s")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check-config", help="validate a config without touching the robot (exit 2 if bad)")
    check.add_argument("config", metavar="PATH")
    _add_run(sub, DEFAULT_CONFIG)
    _add_viewers(sub)
    _add_robot_tools(sub, DEFAULT_CONFIG)
    _add_sim(sub, DEFAULT_CONFIG)
    return parser


def _add_run(sub, default_config) -> None:
    """myod run: the daemon."""
    run = sub.add_parser("run", help="run the control loop (default: the virtual arm, until Ctrl-C)")
    run.add_argument("--config", help=f"YAML config (default: {default_config}; with --resume: the recording's)")
    run.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this much robot time")
    run.add_argument("--lockstep", action="store_true",
                     help="simulation only: advance exactly one period per cycle, as fast as possible")
    run.add_argument("--seed", type=int, help="override the config's seed")
    run.add_argument("--backend", metavar="NAME",
                     help="override backend.name, e.g. sim: the virtual arm without the CAN path (fastest lockstep)")
    run.add_argument("--scenario", metavar="NAME",
                     help="sim backends: a scenario from configs/scenarios/ (load, post, hand, schedule), "
                          "or the path of a scenario file of your own (.yaml)")
    run.add_argument("--resume", metavar="FILE.mcap",
                     help="continue from a recording's controller snapshot (and, in simulation, its physics)")
    run.add_argument("--at", type=float, metavar="SECONDS", help="with --resume: the snapshot at or before this time "
                     "(default: the last one)")
    run.add_argument("--controller-only", action="store_true",
                     help="with --resume: restore the controller's history only, not the simulated arm")
    run.add_argument("--no-zenoh", action="store_true", help="do not start the Zenoh interface")
    run.add_argument("--record", metavar="FILE.mcap", help="record state, controller, events and ground truth")
    run.add_argument("--can-log", metavar="FILE",
                     help="CAN backends: log all bus traffic (.log is read by cantools decode; .asc, .blf)")


def _add_viewers(sub) -> None:
    """The tools that watch a robot or read its recordings: tui, analyze, record."""
    tui = sub.add_parser("tui", help="terminal UI: watch a robot, tune kappa and tau, E-stop")
    tui.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                     help="the daemon's (or router's) Zenoh endpoint (default: %(default)s)")
    tui.add_argument("--robot", help="robot name (default: the first one alive)")
    analyze = sub.add_parser("analyze", help="figures (PNG) and a JSON summary of a recording")
    analyze.add_argument("file", metavar="FILE.mcap")
    analyze.add_argument("--out", required=True, metavar="DIR")
    analyze.add_argument("--muscles", help="comma-separated muscle names for the per-muscle figures")
    record = sub.add_parser("record", help="record a running robot over Zenoh into an MCAP file")
    record.add_argument("file", metavar="FILE.mcap")
    record.add_argument("--robot", default="arm", help="robot name (default: %(default)s)")
    record.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    record.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")


def _add_robot_tools(sub, default_config) -> None:
    """The tools that work on the robot itself: guard, jog, check-wiring, calibrate, scan, dbc."""
    guard = sub.add_parser("guard", help="motor-board profile: send duty 0 to every motor when the daemon goes "
                           "quiet (boards without a timeout)")
    guard.add_argument("--config", required=True, help="the daemon's config (backend can, profile motor-board)")
    guard.add_argument("--silence-ms", type=float, default=50.0, help="take over after this long without a "
                       "command frame (default: %(default)s)")
    guard.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")
    jog = sub.add_parser("jog", help="move one tendon through the tension watchdog; the others hold at pretension")
    jog.add_argument("muscle")
    where = jog.add_mutually_exclusive_group(required=True)
    where.add_argument("--by", type=float, metavar="DL", help="to this l, relative to the safe posture l = 0")
    where.add_argument("--to", type=float, metavar="L", help="to this l (-1 .. 1)")
    jog.add_argument("--speed", type=float, default=0.5, help="l units per second (default: %(default)s)")
    jog.add_argument("--hold", type=float, default=2.0, metavar="SECONDS", help="stay there this long, then "
                     "ramp home (default: %(default)s)")
    jog.add_argument("--config", default=str(default_config), help="default: %(default)s")
    jog.add_argument("--lockstep", action="store_true", help="simulators: as fast as possible")
    wiring = sub.add_parser("check-wiring", help="shorten each tendon a little in turn and compare the springs' "
                            "answer with the virtual arm's: swapped IDs or cables, reversed motors, dead sensors")
    wiring.add_argument("--config", default=str(default_config), help="default: %(default)s")
    wiring.add_argument("--lockstep", action="store_true", help="simulators: as fast as possible")
    calibrate = sub.add_parser("calibrate", help="find each muscle's zero (the arm on its stand) and usable range "
                               "(the arm free), one muscle at a time through the watchdog; write a calibration file")
    calibrate.add_argument("--config", default=str(default_config), help="default: %(default)s")
    calibrate.add_argument("--write", required=True, metavar="FILE", help="the calibration file to write (entries of "
                           "muscles not calibrated now are kept); reference it from the config as calibration_file")
    calibrate.add_argument("--muscles", help="comma-separated names (default: every connected muscle)")
    calibrate.add_argument("--travel", type=float, default=0.02, metavar="METRES", help="the most a motor may move "
                           "from where it starts (zero search) and from its zero (range sweeps) (default: %(default)s)")
    calibrate.add_argument("--stand-until", type=float, metavar="SECONDS", help="the virtual arm in this process: "
                           "it is on its stand until this robot time (its stand_s); default: ask, and wait for Enter")
    calibrate.add_argument("--lockstep", action="store_true", help="simulators: as fast as possible")
    scan = sub.add_parser("scan", help="list which boards and motors answer on the configured bus(es); sends nothing")
    scan.add_argument("--config", default=str(default_config), help="a can-backend config (default: %(default)s)")
    scan.add_argument("--listen", type=float, default=2.0, metavar="SECONDS", help="how long to listen "
                      "(heartbeats come once a second; default: %(default)s)")
    dbc = sub.add_parser("dbc", help="write the DBC of a config's boards (motor-board profile: for its IDs)")
    dbc.add_argument("--config", required=True)
    dbc.add_argument("--out", metavar="FILE", help="write here (default: standard output)")


def _add_sim(sub, default_config) -> None:
    """myod sim: the virtual arm and its boards as a process of their own."""
    sim = sub.add_parser("sim", help="run the virtual arm and its boards as a process of their own")
    sim.add_argument("--config", default=str(default_config), help="virtual-arm config (default: %(default)s)")
    sim.add_argument("--listen", default="127.0.0.1:29536", metavar="HOST:PORT",
                     help="serve the boards' bus over TCP, socketcand protocol (default: %(default)s)")
    sim.add_argument("--interface", help="use this python-can interface instead, e.g. socketcan")
    sim.add_argument("--channel", help="with --interface: its channel, e.g. vcan0")
    sim.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")
    sim.add_argument("--seed", type=int, help="override the config's seed")
    sim.add_argument("--scenario", metavar="NAME", help="a scenario from configs/scenarios/, or a .yaml path")
    sim.add_argument("--power-on-after", type=float, default=0.0, metavar="SECONDS",
                     help="the boards answer only after this long (boards powered after the PC)")
    sim.add_argument("--stand", type=float, default=None, metavar="SECONDS",
                     help="the arm rests on its calibration stand for this long, or until SIGUSR1 takes it off "
                          "(backend option stand_s)")
    sim.add_argument("--unplug", action="append", default=[], metavar="MUSCLE",
                     help="this muscle's board sends nothing (its motor board; with myod's profile the whole board)")

class Interrupted(KeyboardInterrupt):
    """A stop signal before the control loop runs: start-up ends, and what was armed is disarmed on the
    way out. A KeyboardInterrupt, so no library's ``except Exception`` swallows it."""


class Signals:
    """SIGINT, SIGTERM and SIGHUP stop myod the way a tendon robot must: they set ``stop``; the loop then
    ramps to the safe posture, and start-up ends at its next checkpoint. Only inside ``interruptible()``
    (waits for the robot) does the handler raise Interrupted at once: an exception raised while an
    extension module initialises (numpy, mujoco, pydantic-core) turns into an ImportError or a panic.
    SIGUSR1 asks for one status line in the log. A second stop signal does not cut the ramp short."""

    STOP = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.stop = False
        self.signal_name = ""
        self.running = False
        self.status_requested = False
        self._interruptible = False
        self._previous: dict = {}

    def checkpoint(self) -> None:
        """Between start-up steps: end start-up now if a stop signal came."""
        if self.stop and not self.running:
            raise Interrupted(self.signal_name)

    @contextlib.contextmanager
    def interruptible(self):
        self.checkpoint()
        self._interruptible = True
        try:
            yield
        finally:
            self._interruptible = False

    def install(self) -> None:
        for signum in self.STOP:
            self._previous[signum] = signal.signal(signum, self._on_stop)
        self._previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, self._on_status)

    def restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _on_stop(self, signum: int, frame: object) -> None:
        self.stop, self.signal_name = True, signal.Signals(signum).name
        if self._interruptible and not self.running:
            raise Interrupted(self.signal_name)

    def _on_status(self, signum: int, frame: object) -> None:
        self.status_requested = True


signals = Signals()


def _run(args: argparse.Namespace) -> int:
    from myod.config import config_warnings

    config, snapshot, scenario = _run_config(args)
    for warning in config_warnings(config):
        log.warning("%s", warning)
    signals.checkpoint()
    session = _open_zenoh(config, args)  # before the robot is armed: a bad endpoint is a config error
    try:
        loop = _start_robot(config, snapshot, args)
    except BaseException:
        if session is not None:
            session.close()
        raise
    code, tracker = _drive(loop, config, session, args)
    _print_summary(_summary(loop, tracker))
    return code


def _run_config(args: argparse.Namespace):
    """The effective config of ``myod run``: file or recording, then the command line's overrides."""
    from myod.registry import backend_entry
    from myod.config import ConfigError, load_config, parse_config, parse_yaml

    snapshot = None
    if args.resume:
        from myod.interfaces.record import read_attachments, read_snapshot

        try:
            snapshot = read_snapshot(args.resume, args.at)
            recorded = read_attachments(args.resume).get("config.yaml")
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--resume: {exc}") from None
        if args.config is None:
            if recorded is None:
                raise ConfigError(f"--resume: {args.resume} holds no config; give --config")
            config = parse_config(parse_yaml(recorded, args.resume), f"{args.resume} (config.yaml)")
        else:
            config = load_config(args.config)
    elif args.at is not None or args.controller_only:
        raise ConfigError("--at and --controller-only: only with --resume")
    else:
        config = load_config(args.config)
    if args.seed is not None:
        config = parse_config(dict(config.model_dump(), seed=args.seed), "--seed")
    if args.backend is not None:
        config = _with_backend_name(config, args.backend)
    scenario = None
    if args.scenario:
        from sim_backend.scenarios import apply_scenario, load_scenario

        config, scenario = apply_scenario(config, args.scenario), load_scenario(args.scenario)
    if args.can_log:
        if "can_log" not in backend_entry(config.backend.name).options.model_fields:
            raise ConfigError(f"--can-log: backend {config.backend.name!r} has no CAN bus")
        options = dict(config.backend.options, can_log=args.can_log)
        config = config.model_copy(update={"backend": config.backend.model_copy(update={"options": options})})
    if args.duration is not None and not 0 < args.duration <= 1e7:
        raise ConfigError(f"--duration: must be > 0 and at most 1e7 s (got {args.duration})")
    if args.lockstep and args.duration is None:
        if scenario is None:
            raise ConfigError("--lockstep: needs --duration (a lockstep run goes as fast as it can)")
        args.duration = scenario.duration_s
    return config, snapshot, scenario


def _open_zenoh(config, args):
    if not config.zenoh.enabled or args.no_zenoh:
        return None
    from myod.interfaces.zenoh_api import open_session

    return open_session(config.zenoh)  # ConfigError naming zenoh.listen / connect / config_file


def _start_robot(config, snapshot, args):
    """Bring the robot up (a ConnectionError if it does not answer) and build the loop around it.
    From here on a stop signal no longer interrupts: the loop ramps to the safe posture instead."""
    from myod.registry import create_backend
    from myod.config import ConfigError
    from myod.control.loop import ControlLoop

    backend = None
    try:
        with signals.interruptible():  # a robot that does not answer: the wait ends at a signal
            backend = create_backend(config)
        signals.running = True
        if args.lockstep and not backend.supports_lockstep:
            raise ConfigError(f"--lockstep: backend {config.backend.name!r} runs in real time only")
        loop = ControlLoop(config, backend)
        if snapshot is not None:
            _resume(loop, snapshot, robot=not args.controller_only)
    except BaseException:
        if backend is not None:
            backend.close()
        raise
    return loop


class _Reporter:
    """An observer of ``myod run``'s loop (the ``myod.control.observer`` protocol; this module keeps its imports
    light): the systemd watchdog pings (from the loop itself, so a
    stalled loop stops them), the status line or live table, and the status on SIGUSR1."""

    def __init__(self, loop, config, tracker, notifier, args, live) -> None:  # noqa: ANN001
        self.loop, self.config, self.tracker, self.notifier, self.live = loop, config, tracker, notifier, live
        self.lockstep = args.lockstep
        self.every_s = 0.25 if live is not None else 1.0
        self.next_report = time.monotonic() + self.every_s

    def on_cycle(self, cycle) -> None:  # noqa: ANN001 - a Cycle
        from myod.interfaces.status import status_line, status_table

        self.notifier.tick()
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


def _observers(loop, config, session, args):
    """The run's observers, registered with the loop: Zenoh (owning ``session`` from here on), the
    status and the recording, sharing one message builder so that each message is built once per
    cycle. Returns the status tracker."""
    from myod.interfaces.messages import MessageBuilder
    from myod.interfaces.status import StatusTracker

    builder = MessageBuilder(loop)
    if session is not None:
        from myod.interfaces.zenoh_api import ZenohInterface

        loop.add_observer(ZenohInterface(config, loop, session, builder))  # closes the session if it fails
    tracker = StatusTracker(loop, loop.backend)
    loop.add_observer(tracker)
    if args.record:
        from myod.interfaces.record import LoopRecorder

        loop.add_observer(LoopRecorder(args.record, config, loop, builder))
    return tracker


def _drive(loop, config, session, args) -> int:
    """Run the loop until stopped, ramp to the safe posture, close everything. Returns the exit code."""
    from rich.console import Console
    from rich.live import Live

    from myod.service.realtime import take_realtime
    from myod.service.sdnotify import Notifier
    from myod.interfaces.status import status_table

    tracker = None
    try:
        tracker = _observers(loop, config, session, args)
        notifier = Notifier()
        take_realtime(config.process.realtime_priority)
        console = Console(stderr=True)
        interactive = console.is_terminal and not args.lockstep
        log.info("running %s on backend %r at %g Hz%s", config.robot, config.backend.name, config.rate_hz,
                 " (lockstep)" if args.lockstep else "")

        def run_and_stop(live) -> None:  # noqa: ANN001
            loop.add_observer(_Reporter(loop, config, tracker, notifier, args, live))
            notifier.ready(f"RUNNING on {config.backend.name} at {config.rate_hz:g} Hz")
            loop.run(duration_s=args.duration, lockstep=args.lockstep, should_stop=lambda: signals.stop)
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
    return (EXIT_LINK_LOST if loop.link_lost else EXIT_OK), tracker


def _summary(loop, tracker) -> dict:
    from myod.interfaces.status import summary

    figures = summary(loop, tracker)
    health = loop.backend.health()
    if health:
        figures["backend"] = health
    return figures


def _resume(loop, snapshot: dict, *, robot: bool) -> None:
    """loop.restore, its errors as config errors (its event says what was restored)."""
    from myod.config import ConfigError

    try:
        loop.restore(snapshot, robot=robot)
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"--resume: the snapshot does not fit this config: {exc}") from None


def _check_config(args: argparse.Namespace) -> int:
    """For ExecStartPre: everything load_config checks (keys, types, bounds, the backend's options and
    muscles), nothing that touches the robot."""
    from myod.config import config_warnings, load_config

    config = load_config(args.config)
    for warning in config_warnings(config):
        print(f"WARNING: {warning}", file=sys.stderr)
    from myod.registry import backend_entry

    bringup = backend_entry(config.backend.name).describe_bringup(config)
    connected = sum(m.connected for m in config.muscles)
    if bringup:
        print(bringup)
    print(f"{args.config}: ok (robot {config.robot}, backend {config.backend.name}, {len(config.muscles)} muscles, "
          f"{connected} connected, {config.rate_hz:g} Hz)")
    return 0


def _with_backend_name(config, name: str):
    """The config with another backend, validated again (its options must suit the new backend)."""
    from myod.config import parse_config

    data = config.model_dump()
    data["backend"]["name"] = name
    return parse_config(data, "--backend")


def _print_summary(figures: dict) -> None:
    from myod.interfaces.status import plain

    figures = plain(figures)
    width = max(len(k) for k in figures)
    print("summary:")
    for key, value in figures.items():
        print(f"  {key:<{width}}  {value}")


def _analyze(args: argparse.Namespace) -> int:
    from myod.analysis.analyze import analyze, load
    from myod.config import ConfigError

    indices = None
    if args.muscles:
        names = load(args.file).muscles
        wanted = [n.strip() for n in args.muscles.split(",")]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            raise ConfigError(f"--muscles: unknown {', '.join(unknown)}; the recording has {', '.join(names)}")
        indices = [names.index(n) for n in wanted]
    try:
        with signals.interruptible():  # the imports are done: Ctrl-C ends a long analysis at once
            summary = analyze(args.file, args.out, indices, show_progress=sys.stderr.isatty())
    except (OSError, ValueError) as exc:
        print(f"myod analyze: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in summary.items() if k != "dominant_frequency_per_window_hz"}, indent=2))
    return 0


def _record(args: argparse.Namespace) -> int:
    """A Zenoh subscriber writing MCAP: a remote machine can record a robot."""
    import queue

    from myod.interfaces.client import MyodClient, MyodError
    from myod.interfaces.record import Recorder

    signals.running = True
    inbox: queue.SimpleQueue = queue.SimpleQueue()  # Zenoh threads only enqueue; this thread writes
    with MyodClient(args.connect) as client:
        try:
            config_text = client.config_yaml(args.robot)
        except MyodError as exc:
            print(f"myod record: {exc}", file=sys.stderr)
            return 1
        recorder = Recorder(args.file, args.robot, config_text)
        for topic in ("state", "controller", "events", "ground_truth", "snapshot"):
            client.subscribe(args.robot, topic, lambda m, topic=topic: inbox.put((topic, m)))
        log.info("recording %s into %s", args.robot, args.file)
        start = time.monotonic()
        try:
            while not signals.stop and (args.duration is None or time.monotonic() - start < args.duration):
                try:
                    topic, message = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                recorder.write(topic, message["schema"], json.dumps(message), message.get("time", 0.0))
        finally:
            recorder.close()
    print(f"recorded {recorder.messages} messages into {args.file}")
    return 0


def _guard(args: argparse.Namespace) -> int:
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
    log.info("guarding %d motors on %s: duty 0 after %g ms without a command", len(config.muscles),
             config.backend_options().channel, args.silence_ms)
    try:
        guard.run(lambda: signals.stop or (args.duration is not None and time.monotonic() - start > args.duration),
                  tick=notifier.tick)
    finally:
        guard.transport.close()
    _print_summary({"took_over": guard.episodes, "zero_frames_sent": guard.zero_frames,
                    "link_lost": guard.transport.lost})
    return EXIT_LINK_LOST if guard.transport.lost else EXIT_OK


def _jog(args: argparse.Namespace) -> int:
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
    with _operator_tool(config, args.lockstep, "the jog has ended") as loop:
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


@contextlib.contextmanager
def _operator_tool(config, lockstep: bool, ended: str, summary: bool = True):
    """The robot brought up for a tool that drives it through the loop and watchdog (jog, check-wiring);
    afterwards waiting requests are refused, the backend closed (boards hold), the summary printed."""
    from types import SimpleNamespace

    from myod.interfaces.status import StatusTracker

    loop = _start_robot(config, None, SimpleNamespace(lockstep=lockstep, controller_only=False))
    try:
        yield loop
    finally:
        loop.requests.close(ended)
        loop.backend.close()
    if summary:
        _print_summary(_summary(loop, StatusTracker(loop, loop.backend)))


def _check_wiring(args: argparse.Namespace) -> int:
    from myod.registry import create_backend
    from myod.config import load_config, parse_config
    from myod.control.loop import ControlLoop
    from myod.bringup.wiring import diagnose, responses

    config = load_config(args.config)
    model_data = config.model_dump()
    model_data["backend"] = {"name": "sim", "options": {}}
    model_config = parse_config(model_data, "the model of this arm")
    model_backend = create_backend(model_config)
    try:
        model_loop = ControlLoop(model_config, model_backend)
        log.info("the virtual arm's answer to each jog (the model)")
        expected = responses(model_loop, lockstep=True, should_stop=lambda: signals.stop)
    finally:
        model_backend.close()
    with _operator_tool(config, args.lockstep, "the wiring check has ended", summary=False) as loop:
        log.info("the robot's answer to each jog")
        measured = responses(loop, lockstep=args.lockstep, should_stop=lambda: signals.stop)
        loop.shutdown(lockstep=args.lockstep)
    findings = diagnose(measured, expected, loop._connected_idx)
    for finding in findings:
        print(finding)
    if signals.stop:
        print(f"stopped by {signals.signal_name}: not every muscle was checked", file=sys.stderr)
        return EXIT_OK
    if not findings:
        print(f"wiring ok: each of the {len(expected)} muscles answered as its model does")
    return EXIT_NO_ROBOT if findings else EXIT_OK


def _calibrate(args: argparse.Namespace) -> int:
    """``myod.bringup.calibrate`` on the robot brought up with wide provisional ranges; a before/after table, the
    file written only when every chosen muscle was measured."""
    from myod.bringup.calibrate import Calibrator, Limits, provisional
    from myod.config import ConfigError, load_config

    config = load_config(args.config, calibration_may_be_missing=True)
    connected = [m.name for m in config.muscles if m.connected]
    chosen = connected if not args.muscles else [n.strip() for n in args.muscles.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in connected]
    if unknown or not chosen:
        raise ConfigError(f"--muscles: not connected muscles: {', '.join(unknown) or '(none given)'}; "
                          f"one or more of {', '.join(connected)}")
    if not 0.002 <= args.travel <= 0.2:
        raise ConfigError(f"--travel: 0.002 to 0.2 m (got {args.travel:g})")
    if args.stand_until is None:
        _ask("Put the arm on its stand (held in its neutral posture, hanging), then press Enter")
    with _operator_tool(provisional(config, args.travel), args.lockstep, "the calibration has ended",
                        summary=False) as loop:
        if args.stand_until is not None and not loop.backend.supports_lockstep:
            raise ConfigError("--stand-until: only for the virtual arm in this process, whose clock is the loop's; "
                              "with boards on a bus, answer the prompts (myod sim: SIGUSR1 takes the arm off)")
        if args.stand_until is not None and loop.stats.robot_time_s >= args.stand_until:
            raise ConfigError(f"--stand-until: robot time is already {loop.stats.robot_time_s:.1f} s")
        calibrator = Calibrator(loop, Limits.from_config(config, args.travel), chosen, lockstep=args.lockstep,
                                should_stop=lambda: signals.stop, report=lambda text: print(text, flush=True))
        problem = calibrator.run(_stand_timer(args.stand_until) if args.stand_until is not None else _ask_release)
        loop.shutdown(lockstep=args.lockstep)
    found = calibrator.calibration_of(config)
    _calibration_table(config, found, calibrator)
    if problem:
        print(f"calibration incomplete ({problem}): {args.write} not written", file=sys.stderr)
    else:
        _write_calibration(args.write, config, found, calibrator, args)
    _print_summary({"complete": problem is None, **calibrator.measurements_mm()})
    if problem:
        return EXIT_LINK_LOST if loop.link_lost else 1
    return EXIT_OK


def _stand_timer(stand_until: float):
    """The arm leaves its stand at robot time ``stand_until`` (the virtual arm's stand_s)."""
    def wait(calibrator) -> str | None:  # noqa: ANN001
        now = calibrator.loop.stats.robot_time_s
        if now >= stand_until:
            return f"the zeros took until robot time {now:.1f} s, past --stand-until {stand_until:g}: not trusted"
        calibrator.hold(stand_until - now)
        return None
    return wait


def _ask_release(calibrator) -> str | None:  # noqa: ANN001
    """Ask the operator to take the arm off its stand, holding every tendon at its zero meanwhile."""
    import threading

    answer: list[str] = []
    print("Take the arm off its stand, then press Enter", end=": ", flush=True)
    reader = threading.Thread(target=lambda: answer.append(sys.stdin.readline()), daemon=True)
    reader.start()
    while reader.is_alive() and calibrator.hold(0.5):
        pass
    print(flush=True)
    return "standard input closed before the arm was taken off its stand" if answer == [""] else None


def _ask(prompt: str) -> None:
    """A question answered with Enter; standard input closed is no answer."""
    print(prompt, end=": ", flush=True)
    with signals.interruptible():
        answer = sys.stdin.readline()
    if not answer:
        from myod.config import ConfigError

        raise ConfigError("calibrate: standard input is closed, so nobody can confirm the stand; for the virtual "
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
    from datetime import datetime, timezone
    from pathlib import Path

    from myod.config import read_calibration_file

    target = Path(path)
    entries = {name: c.model_dump() for name, c in read_calibration_file(target).items()} if target.exists() else {}
    entries.update(found)
    limits = calibrator.limits
    lines = [f"# myod calibrate, {datetime.now(timezone.utc).isoformat(timespec='seconds')}, from {args.config}",
             "# zero: where the spring showed pretension with the arm on its stand; half range: the smaller of",
             f"# the reaches to the release level (s = {limits.low_s:+.3f}) and to s = {limits.high_s:+.3f}, at most "
             f"{1000 * limits.travel_m:g} mm, at least {1000 * limits.min_half_range_m:g} mm.",
             "# spring_max_m is the spring's full scale from its data sheet (kept as configured).",
             "muscles:"]
    for name in [m.name for m in config.muscles if m.name in entries] + [n for n in entries if
                                                                        n not in config.muscle_names]:
        e = entries[name]
        lines.append(f"  {name}: {{length_min_m: {e['length_min_m']:.6f}, length_max_m: {e['length_max_m']:.6f}, "
                     f"spring_max_m: {e['spring_max_m']}}}")
    target.write_text("\n".join(lines) + "\n")
    read_calibration_file(target)  # what was written reads back
    print(f"wrote {target} ({len(found)} muscles calibrated now, {len(entries)} in the file)")
    config_path = Path(args.config)
    if config.calibration_file is None or \
            (config_path.parent / config.calibration_file).resolve() != target.resolve():
        print(f"to use it, add to {config_path}:  calibration_file: "
              f"{os.path.relpath(target.resolve(), config_path.parent.resolve())}"
              "  (and remove the muscles' own calibration: entries)")


def _scan(args: argparse.Namespace) -> int:
    from drivers.scan import scan
    from myod.config import ConfigError, load_config

    if not 1.2 <= args.listen <= 60:
        raise ConfigError(f"--listen: 1.2 to 60 s (got {args.listen:g}); heartbeats come once a second")
    config = load_config(args.config)
    with signals.interruptible():
        report = scan(config, args.listen)
    print("\n".join(report.lines()))
    if report.missing:
        print(f"missing: {', '.join(report.missing)}", file=sys.stderr)
        return EXIT_NO_ROBOT
    return EXIT_OK


def _dbc(args: argparse.Namespace) -> int:
    from drivers.motorboard import MotorBoardOptions, motor_board_dbc, motor_ids
    from drivers.protocol import DBC_PATH
    from myod.config import load_config

    config = load_config(args.config)
    options = config.backend_options()
    if getattr(options, "motor_board", None) is not None or getattr(options, "profile", None) == "motor-board":
        board = options.motor_board or MotorBoardOptions()
        text = motor_board_dbc(config.muscle_names, motor_ids(config, board))
    else:
        text = DBC_PATH.read_text()  # myod's own protocol: one DBC for every config
    if args.out:
        with open(args.out, "w") as out:
            out.write(text)
    else:
        sys.stdout.write(text)
    return 0


def _tui(args: argparse.Namespace) -> int:
    from myod.interfaces.tui.app import MyodTui

    signals.restore()  # the app has its own keys; a signal ends it as usual

    MyodTui(connect=args.connect, robot=args.robot).run()
    return 0


def _sim(args: argparse.Namespace) -> int:
    from myod.config import ConfigError, load_config, parse_config
    from sim_backend.process import SimProcess

    config = load_config(args.config)
    if args.seed is not None:
        config = parse_config(dict(config.model_dump(), seed=args.seed), "--seed")
    if args.scenario:
        from sim_backend.scenarios import apply_scenario

        config = apply_scenario(config, args.scenario)
    if args.stand is not None:
        data = config.model_dump()
        data["backend"]["options"]["stand_s"] = args.stand
        config = parse_config(data, "--stand")
    if not 0 <= args.power_on_after <= 600:
        raise ConfigError(f"--power-on-after: 0 to 600 s (got {args.power_on_after:g})")
    if (args.interface is None) != (args.channel is None):
        raise ConfigError("--interface and --channel: give both or neither")
    host, _, port = args.listen.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--listen: expected HOST:PORT, got {args.listen!r}")
    unknown = [name for name in args.unplug if name not in config.muscle_names]
    if unknown:
        raise ConfigError(f"--unplug: no such muscle {', '.join(unknown)}")
    process = SimProcess(config, listen=(host, int(port)), interface=args.interface, channel=args.channel)
    process.unplug([config.muscle_names.index(name) for name in args.unplug])
    try:
        log.info("virtual arm boards on %s", process.where)
        signals.running = True
        process.run(should_stop=lambda: _sim_signals(process), duration_s=args.duration,
                    power_on_after_s=args.power_on_after)
    finally:
        process.close()
    _print_summary({"tip_motion_std_m": process.tip_motion_std_m(), "dislocations": process.setup.arm.dislocations,
                    **process.boards_summary()})
    return 0


def _sim_signals(process) -> bool:  # noqa: ANN001
    """For ``myod sim``, each tick: SIGUSR1 takes the arm off its stand; True when a stop signal came."""
    if signals.status_requested:
        signals.status_requested = False
        process.take_off_stand()
    return signals.stop


def main(argv: list[str] | None = None) -> int:
    signals.reset()
    signals.install()  # first of all: a signal at any moment of start-up ends quietly
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:  # Interrupted: a stop signal before the loop ran
        name = str(exc) or "SIGINT"
        print(f"myod: stopped by {name} before the robot was driven", file=sys.stderr)
        return EXIT_OK
    finally:
        signals.restore()
        from myod.service import logs

        logs.flush()


def _main(argv: list[str] | None) -> int:
    from myod.service import logs

    args = _parser().parse_args(argv)
    logs.setup(args.log_level)
    from myod.config import ConfigError

    try:
        commands = {"run": _run, "sim": _sim, "tui": _tui, "check-config": _check_config, "record": _record,
                    "analyze": _analyze, "guard": _guard, "dbc": _dbc, "scan": _scan, "jog": _jog, "check-wiring": _check_wiring,
                    "calibrate": _calibrate}
        return commands[args.command](args)
    except ConnectionError as exc:
        print(f"myod: cannot reach the robot: {exc}", file=sys.stderr)
        return EXIT_NO_ROBOT
    except ConfigError as exc:
        print(f"myod: configuration error\n{_indent(str(exc))}", file=sys.stderr)
        return EXIT_CONFIG


def _indent(text: str) -> str:
    return "\n".join("  " + line for line in text.splitlines())


if __name__ == "__main__":
    sys.exit(main())
