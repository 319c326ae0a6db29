"""``myod``: the command line. ``myod run`` drives the robot (by default the virtual arm) with DEP.

Exit codes of ``myod run``: 0 stopped as asked (a signal, the end of ``--duration``); 1 the robot did not
answer at start-up; 2 a configuration error (nothing was armed); 3 the robot link was lost mid-run; 4 it never
drove the robot; 5 ``--find-kappa`` found no kappa_c.

Only a few standard modules are imported here at first: the signal handlers are in place before the
heavy imports (numpy, mujoco, zenoh), so a Ctrl-C at any moment after the interpreter has loaded this
module ends quietly. (Before that, in the first few tens of milliseconds, it is CPython's own.)
"""

from __future__ import annotations

import argparse
import importlib
import sys

from myod.cli.common import EXIT_CONFIG, EXIT_NO_ROBOT, EXIT_OK, indent, signals


# command -> (module of myod.cli, function): imported only when run, each with its heavy imports inside.
COMMANDS = {
    "run": ("run", "run"), "check-config": ("viewers", "check_config"), "analyze": ("viewers", "analyze"),
    "record": ("viewers", "record"), "tui": ("viewers", "tui"), "guard": ("robot", "guard"), "jog": ("robot", "jog"),
    "check-wiring": ("robot", "check_wiring"), "calibrate": ("robot", "calibrate"), "scan": ("robot", "scan"),
    "dbc": ("robot", "dbc"), "sim": ("sim", "sim"), "params": ("viewers", "params"),
    "render": ("viewers", "render"), "explore": ("explore", "explore"),
}


def _version() -> str:
    """The installed distribution's version, or the checkout's (not installed: pyproject's)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("myod")
    except PackageNotFoundError:
        return "(not installed)"


def _parser() -> argparse.ArgumentParser:
    from myod.config import DEFAULT_CONFIG

    parser = argparse.ArgumentParser(prog="myod", description="Self-organised DEP control for tendon-driven robots.")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"],
                        help="(before the command) default: %(default)s")
    parser.add_argument("--version", action="version", version=f"myod {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    parser.commands = sub.choices  # name -> its parser: a wrong flag gets that command's usage
    check = sub.add_parser("check-config", help="validate a config without touching the robot (exit 2 if bad)")
    check.add_argument("config", metavar="PATH")
    _add_run(sub, DEFAULT_CONFIG)
    _add_viewers(sub)
    _add_robot_tools(sub, DEFAULT_CONFIG)
    _add_sim(sub, DEFAULT_CONFIG)
    _add_explore(sub)
    return parser


def _add_run(sub, default_config) -> None:
    """myod run: the daemon."""
    run = sub.add_parser("run", help="run the control loop (default: the virtual arm, until Ctrl-C)")
    run.add_argument("--config", help=f"YAML config (default: {default_config}; with --resume: the recording's)")
    run.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this much robot time")
    run.add_argument("--lockstep", action="store_true",
                     help="simulation only: advance exactly one period per cycle, as fast as possible")
    run.add_argument("--seed", type=int, help="override the config's seed")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="change one config key for this run (repeatable; VALUE as in YAML), e.g. --set dep.kappa=0.3 "
                          "--set safety.hold_ramp_s=3; checked as the config is")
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
    run.add_argument("--partial", action="store_true", help="with --resume: " + PARTIAL_HELP)
    run.add_argument("--no-zenoh", action="store_true", help="do not start the Zenoh interface")
    run.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                     help="listen here instead of zenoh.listen, e.g. tcp/127.0.0.1:7448 for a second daemon "
                          "(repeatable)")
    run.add_argument("--foxglove", action="store_true",
                     help="serve Foxglove live over WebSocket (foxglove: in the config; docs/foxglove.md)")
    run.add_argument("--foxglove-port", type=int, metavar="PORT", help="its port (default foxglove.port, 8765)")
    run.add_argument("--record", metavar="FILE.mcap", help="record state, controller, events and ground truth")
    run.add_argument("--find-kappa", nargs="?", const="0.01:0.6:0.01", metavar="FROM:TO:STEP",
                     help="raise kappa in stairs (default 0.01:0.6:0.01) until the arm first moves by itself, report "
                          "kappa_c and stop; aborted (kappa back to FROM) by any trip, hold or E-stop (docs/explore.md)")
    run.add_argument("--find-kappa-dwell", type=float, default=10.0, metavar="SECONDS",
                     help="with --find-kappa: how long each stair lasts (default: %(default)s)")
    run.add_argument("--can-log", metavar="FILE",
                     help="CAN backends: log all bus traffic (.log is read by cantools decode; .asc, .blf)")


def _add_viewers(sub) -> None:
    """The tools that watch a robot or read its recordings: tui, analyze, record."""
    tui = sub.add_parser("tui", help="terminal UI: watch a robot, tune kappa and tau, E-stop")
    tui.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                     help="the daemon's (or router's) Zenoh endpoint (default: %(default)s)")
    tui.add_argument("--robot", help="robot name (default: the first one alive)")
    tui.add_argument("--config", metavar="PATH", help="the daemon's config file: the w key writes the live "
                     "parameters back into it (comments kept)")
    params = sub.add_parser("params", help="save: write a running daemon's live parameters back into its config "
                            "file (comments and layout kept)")
    params.add_argument("action", choices=["save"])
    params.add_argument("config", metavar="PATH", help="the config file to update")
    params.add_argument("--robot", default="arm", help="robot name (default: %(default)s)")
    params.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    analyze = sub.add_parser("analyze", help="figures (PNG) and a JSON summary of a recording")
    analyze.add_argument("file", metavar="FILE.mcap")
    analyze.add_argument("--out", required=True, metavar="DIR")
    analyze.add_argument("--muscles", help="comma-separated muscle names for the per-muscle figures")
    analyze.add_argument("--partial", action="store_true", help=PARTIAL_HELP)
    render = sub.add_parser("render", help="a video (MP4, H.264) of a simulated run's recording: the arm drawn by "
                            "MuJoCo offscreen, its tendons coloured by tension")
    render.add_argument("file", metavar="FILE.mcap", help="written by myod run --record on a simulator backend")
    render.add_argument("--out", required=True, metavar="VIDEO.mp4")
    render.add_argument("--fps", type=int, default=30, help="frames per second (default 30)")
    render.add_argument("--size", default="640x480", metavar="WxH", help="pixels (default 640x480)")
    render.add_argument("--start", type=float, metavar="S", help="from this robot time, s")
    render.add_argument("--end", type=float, metavar="S", help="until this robot time, s")
    render.add_argument("--partial", action="store_true", help=PARTIAL_HELP)
    record = sub.add_parser("record", help="record a running robot over Zenoh into an MCAP file")
    record.add_argument("file", metavar="FILE.mcap")
    record.add_argument("--robot", default="arm", help="robot name (default: %(default)s)")
    record.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    record.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")


def _add_check_wiring(sub, default_config) -> None:
    wiring = sub.add_parser("check-wiring", help="shorten each tendon a little in turn and compare the springs' "
                            "answer with the virtual arm's: swapped IDs or cables, reversed motors, dead sensors")
    wiring.add_argument("--config", default=str(default_config), help="default: %(default)s")
    wiring.add_argument("--write", metavar="FILE", help="motor-board profile: write each motor's measured signs and "
                        "spring zero to this wiring file (entries of motors not probed now are kept); reference it "
                        "from the config as wiring_file")
    wiring.add_argument("--muscles", help="comma-separated names to probe (default: every connected muscle)")
    wiring.add_argument("--only", choices=("signs", "jogs"), help="motor-board profile: only the open-loop probe "
                        "of the signs (the arm on its stand), or only the jogs against the model (signs as configured)")
    wiring.add_argument("--stand-until", type=float, metavar="SECONDS", help="the virtual arm in this process: it is "
                        "on its stand until this robot time (its stand_s); default: ask, and wait for Enter")
    wiring.add_argument("--probe-duty", type=float, default=600.0, metavar="DUTY", help="|duty| of each probing "
                        "push, of the boards' 4000 (default: %(default)s)")
    wiring.add_argument("--probe-travel", type=float, metavar="METRES", help="how far each push moves the motor "
                        "(default: 1.5 x the spring's pretension deflection + 4 mm, at most 0.05)")
    wiring.add_argument("--lockstep", action="store_true", help="simulators: as fast as possible")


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
    _add_check_wiring(sub, default_config)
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
    calibrate.add_argument("--ranges", choices=("alone", "guided"), default="alone", help="alone: each muscle moved "
                           "by itself, the others holding (soft springs); guided: every tendon follows at pretension "
                           "while the arm is moved by hand through its working range (stiff springs: MyoMuscles) "
                           "(default: %(default)s)")
    calibrate.add_argument("--guided-until", type=float, metavar="SECONDS", help="--ranges guided, the virtual arm "
                           "in this process: its hand (backend option guide) is done by this robot time; default: "
                           "ask, and wait for Enter")
    calibrate.add_argument("--lockstep", action="store_true", help="simulators: as fast as possible")
    scan = sub.add_parser("scan", help="list which boards and motors answer on the configured bus(es), how often "
                          "each ID reports and each bus's load; sends nothing")
    scan.add_argument("--config", default=str(default_config), help="a can-backend config (default: %(default)s)")
    scan.add_argument("--listen", type=float, default=2.0, metavar="SECONDS", help="how long to listen "
                      "(heartbeats come once a second; default: %(default)s)")
    scan.add_argument("--json", action="store_true", help="the report as one JSON object (for scripts)")
    dbc = sub.add_parser("dbc", help="write the DBC of a config's boards (motor-board profile: for its IDs)")
    dbc.add_argument("--config", required=True)
    dbc.add_argument("--out", metavar="FILE", help="write here (default: standard output)")


PARTIAL_HELP = ("a damaged or truncated recording: use what comes before the damage (without it: refused, naming "
                "the offset)")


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
    sim.add_argument("--fault", action="append", default=[], metavar="MUSCLE:KIND@START+DURATION",
                     help="motor boards: inject a fault START s after the host's first command, for DURATION s; KIND one of silent, encoder_jump, "
                          "omega_inf, encoder_frozen, stalled (the summary reports what the board did meanwhile)")


def _add_explore(sub) -> None:
    """myod explore: the map of what kappa and tau make the virtual arm do."""
    explore = sub.add_parser("explore", help="sweep kappa (and tau) on the virtual arm in lockstep over seeds: what "
                             "the arm does at each, and kappa_c, where it starts moving by itself (a figure, a JSON table)")
    explore.add_argument("--config", help="a simulator config (default: the shipped virtual arm's)")
    explore.add_argument("--backend", metavar="NAME", help="override backend.name, e.g. sim (the fastest)")
    explore.add_argument("--scenario", metavar="NAME", help="a scenario (load, post, hand) in every run")
    explore.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as myod run's --set")
    explore.add_argument("--kappa", default="0.01:0.1:0.01,0.15:0.6:0.05", metavar="START:STOP:STEP|A,B,..",
                         help="the kappas (default: %(default)s)")
    explore.add_argument("--tau", default="40", metavar="START:STOP:STEP|A,B,..", help="the taus, in steps "
                         "(default: %(default)s)")
    explore.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 at every point (default: %(default)s)")
    explore.add_argument("--duration", type=float, default=40.0, metavar="SECONDS",
                         help="robot time of each run; its second half is measured (default: %(default)s)")
    explore.add_argument("--jobs", type=int, metavar="N", help="runs at a time (default: one per core)")
    explore.add_argument("--out", required=True, metavar="DIR", help="writes explore.json and explore.png here")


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

    parser = _parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the command's own usage, not the top level's
        parser.commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    logs.setup(args.log_level)
    from myod.config import ConfigError

    try:
        module, function = COMMANDS[args.command]
        return getattr(importlib.import_module(f"myod.cli.{module}"), function)(args)
    except ConnectionError as exc:
        print(f"myod: cannot reach the robot: {exc}", file=sys.stderr)
        return EXIT_NO_ROBOT
    except ConfigError as exc:
        print(f"myod: configuration error\n{indent(str(exc))}", file=sys.stderr)
        return EXIT_CONFIG



if __name__ == "__main__":
    sys.exit(main())
