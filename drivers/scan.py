"""``myod scan``: which boards and motors answer on each configured bus, and what they say.

Listens only: it sends nothing, so it can run against a robot whatever state its boards are in. For
each expected board (myod's profile) or motor (motor-board profile) it reports whether it answered,
its IDs, its state and latest raw readings next to what the config expects; frames nobody expects are
listed by ID. Both profiles, every bus of the config.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from drivers import protocol as proto
from drivers.motorboard import MotorBoardOptions, Mechanics, motor_ids, profile_protocol
from drivers.transport import CanTransport, open_bus
from myod.config import Config, ConfigError


@dataclass
class ScanReport:
    profile: str
    channels: list[str]
    rows: list[dict] = field(default_factory=list)  # one per expected board or motor
    unknown: Counter = field(default_factory=Counter)  # arbitration id -> frames
    rejected: Counter = field(default_factory=Counter)  # reason -> frames of known IDs that did not decode

    @property
    def missing(self) -> list[str]:
        return [row["name"] for row in self.rows if not row["answered"]]

    def lines(self) -> list[str]:
        out = [f"profile {self.profile}, bus(es) {', '.join(self.channels)}"]
        for row in self.rows:
            status = "ok" if row["answered"] else "NO ANSWER"
            out.append(f"  {row['name']:<20} {row['ids']:<18} {status:<10} {row['details']}")
        for frame_id, n in sorted(self.unknown.items()):
            out.append(f"  unknown ID 0x{frame_id:03x}: {n} frame(s), expected by no board of this config")
        for reason, n in sorted(self.rejected.items()):
            out.append(f"  rejected: {n} frame(s), {reason}")
        return out


def _transports(config: Config) -> tuple[list[CanTransport], object]:
    if config.backend.name != "can":
        raise ConfigError(f"backend.name: myod scan listens on a real bus (backend can), got {config.backend.name!r}; "
                          "for the virtual arm run `myod sim` and scan with its daemon-side config "
                          "(configs/sim-tcp.yaml, configs/motorboard-tcp.yaml)")
    options = config.backend_options()
    buses = [(options.interface, options.channel, options.bus_kwargs)]
    buses += [(b.interface or options.interface, b.channel, b.bus_kwargs) for b in options.extra_buses]
    transports = []
    try:
        for interface, channel, kwargs in buses:
            transports.append(CanTransport(open_bus(interface, channel, options.bitrate, kwargs,
                                                    options.bringup_timeout_s), channel_name=channel))
    except BaseException:
        for transport in transports:
            transport.close()
        raise
    return transports, options


def scan(config: Config, listen_s: float = 2.0) -> ScanReport:
    """Listen for ``listen_s`` (heartbeats come once a second: listen at least 1.2 s) and report."""
    transports, options = _transports(config)
    motor_board = options.profile == "motor-board"
    protocol = profile_protocol(config, options.motor_board or MotorBoardOptions()) if motor_board else proto.Protocol()
    latest: dict[tuple[str, int | None], dict] = {}
    report = ScanReport(options.profile, [t.channel_name for t in transports])
    try:
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            for transport in transports:
                for msg in transport.receive():
                    try:
                        frame = protocol.decode(msg)
                    except proto.FrameError as exc:
                        if exc.reason == "unknown_id":
                            report.unknown[msg.arbitration_id] += 1
                        else:
                            report.rejected[exc.reason] += 1
                        continue
                    latest[(frame.kind, frame.node)] = frame.signals
            time.sleep(0.002)
    finally:
        for transport in transports:
            transport.close()
    if motor_board:
        _motor_rows(config, options, latest, report)
    else:
        _board_rows(config, protocol, latest, report)
    return report


def _motor_rows(config: Config, options, latest: dict, report: ScanReport) -> None:
    board_options = options.motor_board or MotorBoardOptions()
    mechanics = Mechanics(board_options, config.muscle_names)
    n = len(config.muscles)
    counts = np.array([latest.get(("MotorStatus", k), {}).get("Position", 0) for k in range(n)], dtype=float)
    ticks = np.array([latest.get(("MotorAux", k), {}).get("Spring", 0) for k in range(n)], dtype=float)
    metres, springs = mechanics.position_m(counts), mechanics.spring_m(ticks)
    for k, (muscle, ids) in enumerate(zip(config.muscles, motor_ids(config, board_options))):
        status, aux = latest.get(("MotorStatus", k)), latest.get(("MotorAux", k))
        details = []
        if status is not None:
            details.append(f"encoder {int(status['Position'])} counts ({1000 * metres[k]:+.1f} mm), "
                           f"omega {status['Omega']:.2f} counts/ms")
        if aux is not None:
            details.append(f"current {int(aux['Current'])} mA, spring {int(aux['Spring'])} ticks "
                           f"({1000 * springs[k]:.1f} mm)")
        if status is None or aux is None:
            details.append("silent: " + " and ".join(f"0x{i:03x}" for i, seen in
                                                     ((ids.status, status), (ids.status + 1, aux)) if seen is None))
        report.rows.append({"name": muscle.name, "ids": f"cmd 0x{ids.command:03x} st 0x{ids.status:03x}",
                            "answered": status is not None and aux is not None, "details": "; ".join(details)})


def _board_rows(config: Config, protocol: proto.Protocol, latest: dict, report: ScanReport) -> None:
    for board in sorted({proto.board_of(m.id) for m in config.muscles}):
        heartbeat = latest.get(("Heartbeat", board))
        details = "no heartbeat" if heartbeat is None else (
            f"state {proto.STATE_NAMES.get(int(heartbeat['State']), heartbeat['State'])}, "
            f"latched {', '.join(proto.latched_names(int(heartbeat['LatchedFaults']))) or 'none'}, "
            f"up {heartbeat['Uptime']:.1f} s")
        frame_id = protocol.message("Heartbeat", board).frame_id
        report.rows.append({"name": f"board {board}", "ids": f"heartbeat 0x{frame_id:03x}",
                            "answered": heartbeat is not None, "details": details})
    for muscle in config.muscles:
        status = latest.get(("Status", muscle.id))
        details = "silent" if status is None else (f"position {status['Position']:+.2f} mm, spring "
                                                   f"{status['Spring']:.2f} mm, faults {int(status['Faults'])}")
        frame_id = protocol.message("Status", muscle.id).frame_id
        report.rows.append({"name": muscle.name, "ids": f"status 0x{frame_id:03x}",
                            "answered": status is not None, "details": details})
