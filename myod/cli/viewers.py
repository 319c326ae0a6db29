"""The commands that read: check-config, analyze, record (over Zenoh), tui."""

from __future__ import annotations

import argparse
import json
import sys
import time

from myod.cli.common import EXIT_CONFIG, EXIT_NO_ROBOT, log, signals

PROGRESS_EVERY_S = 5.0  # a long step's progress, when stderr is no terminal


def check_config(args: argparse.Namespace) -> int:
    """For ExecStartPre: everything load_config checks (keys, types, bounds, the backend's options and
    muscles), nothing that touches the robot."""
    from myod.config import config_warnings, load_config

    config = load_config(args.config)
    for warning in config_warnings(config):
        print(f"WARNING: {warning}", file=sys.stderr)
    from myod.registry import backend_entry

    entry = backend_entry(config.backend.name)
    bringup = entry.describe_bringup(config)
    not_ready = entry.not_ready_to_drive(config)
    if not_ready:
        print(f"WARNING: myod run and myod calibrate will refuse this robot: {not_ready}", file=sys.stderr)
    for missing in entry.missing_here(config):
        print(f"WARNING: not on this machine: {missing}", file=sys.stderr)
    connected = sum(m.connected for m in config.muscles)
    if bringup:
        print(bringup)
    print(f"{args.config}: ok (robot {config.robot}, backend {config.backend.name}, {len(config.muscles)} muscles, "
          f"{connected} connected, {config.rate_hz:g} Hz)")
    return 0


def render(args: argparse.Namespace) -> int:
    from myod.config import ConfigError

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size: {args.size!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    started = time.monotonic()
    from sim_backend.render import render as render_video  # sets MUJOCO_GL before MuJoCo is imported

    from myod.interfaces.record import RecordingError

    from rich.progress import Progress

    try:
        with Progress(disable=not sys.stderr.isatty()) as bar:
            task = bar.add_task(f"rendering {args.out}", total=None)
            said = [time.monotonic()]

            def progress(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)
                if not sys.stderr.isatty() and time.monotonic() - said[0] >= PROGRESS_EVERY_S:
                    said[0] = time.monotonic()
                    log.info("rendered %d of %d frames", done, total)
            frames = render_video(args.file, args.out, fps=args.fps, width=width, height=height, start_s=args.start,
                                  end_s=args.end, partial=args.partial, progress=progress)
    except (OSError, RecordingError) as exc:
        print(f"myod render: {exc}", file=sys.stderr)
        return EXIT_CONFIG  # what it was given cannot be read
    print(f"{args.out}: {frames} frames ({frames / args.fps:.1f} s at {args.fps} fps, {width}x{height}), "
          f"rendered in {time.monotonic() - started:.1f} s")
    return 0


def analyze(args: argparse.Namespace) -> int:
    from myod.analysis.analyze import analyze, load
    from myod.config import ConfigError

    indices = None
    if args.muscles:
        try:
            names = load(args.file, partial=args.partial).muscles
        except (OSError, ValueError) as exc:
            print(f"myod analyze: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        wanted = [n.strip() for n in args.muscles.split(",")]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            raise ConfigError(f"--muscles: unknown {', '.join(unknown)}; the recording has {', '.join(names)}")
        indices = [names.index(n) for n in wanted]
    try:
        with signals.interruptible():  # the imports are done: Ctrl-C ends a long analysis at once
            summary = analyze(args.file, args.out, indices, show_progress=sys.stderr.isatty(), partial=args.partial)
    except (OSError, ValueError) as exc:
        print(f"myod analyze: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(json.dumps({k: v for k, v in summary.items() if k != "dominant_frequency_per_window_hz"}, indent=2))
    return 0


def record(args: argparse.Namespace) -> int:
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
            return EXIT_NO_ROBOT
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


def tui(args: argparse.Namespace) -> int:
    from myod.interfaces.tui.app import MyodTui

    signals.restore()  # the app has its own keys; a signal ends it as usual

    MyodTui(connect=args.connect, robot=args.robot, config_path=args.config).run()
    return 0


def params(args: argparse.Namespace) -> int:
    """myod params save: the daemon's live parameters into its config file."""
    from myod.config import ConfigError
    from myod.interfaces.client import MyodClient, MyodError
    from myod.interfaces.params_file import ParamsFileError, dep_values, write_params

    with MyodClient(args.connect) as client:
        try:
            values = {name: p["value"] for name, p in client.params(args.robot).items()}
        except MyodError as exc:
            print(f"myod params: {exc}", file=sys.stderr)
            return EXIT_NO_ROBOT
    try:
        write_params(args.config, values)
    except ParamsFileError as exc:
        raise ConfigError(str(exc)) from None
    print(f"{args.config}: " + ", ".join(f"dep.{name} = {value:g}" for name, value in dep_values(values).items()))
    return 0
