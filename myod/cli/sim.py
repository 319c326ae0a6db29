"""``myod sim``: the virtual arm and its boards as a process of their own."""

from __future__ import annotations

import argparse

from myod.cli.common import log, print_summary, signals


def sim(args: argparse.Namespace) -> int:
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
    faults = [parse_fault(text, config.muscle_names) for text in args.fault]
    process = SimProcess(config, listen=(host, int(port)), interface=args.interface, channel=args.channel)
    process.unplug([config.muscle_names.index(name) for name in args.unplug])
    try:
        process.inject(faults)
    except ConfigError:
        process.close()
        raise
    try:
        log.info("virtual arm boards on %s", process.where)
        signals.running = True
        process.run(should_stop=lambda: _sim_signals(process), duration_s=args.duration,
                    power_on_after_s=args.power_on_after)
    finally:
        process.close()
    print_summary(process.summary())
    return 0


def parse_fault(text: str, names: list[str]) -> tuple[int, str, float, float]:
    """``MUSCLE:KIND@START+DURATION`` (seconds of arm time) -> (muscle index, kind, start, duration)."""
    from myod.config import ConfigError
    from sim_backend.motorboards import InjectedFault

    usage = f"--fault: expected MUSCLE:KIND@START+DURATION, e.g. biceps:stalled@8+6 (got {text!r})"
    try:
        muscle, rest = text.split(":", 1)
        kind, rest = rest.split("@", 1)
        start, duration = (float(v) for v in rest.split("+", 1))
    except ValueError:
        raise ConfigError(usage) from None
    if muscle not in names:
        raise ConfigError(f"--fault: no such muscle {muscle!r}")
    if kind not in InjectedFault.KINDS:
        raise ConfigError(f"--fault: kind {kind!r} is not one of {', '.join(InjectedFault.KINDS)}")
    if not (0 <= start <= 1e6 and 0 < duration <= 1e6):
        raise ConfigError(f"--fault: start >= 0 and duration > 0 (got {start:g} + {duration:g})")
    return names.index(muscle), kind, start, duration


def _sim_signals(process) -> bool:  # noqa: ANN001
    """For ``myod sim``, each tick: SIGUSR1 takes the arm off its stand; True when a stop signal came."""
    if signals.status_requested:
        signals.status_requested = False
        process.take_off_stand()
    return signals.stop
