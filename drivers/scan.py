"""``myod scan``: which boards and motors answer on each configured bus, and what they say.

Listens only: it sends nothing, so it can run against a robot whatever state its boards are in. For
each expected board (myod's profile) or motor (motor-board profile) it reports whether it answered,
its IDs, its state and latest raw readings next to what the config expects; frames nobody expects are
listed by ID. Both profiles, every bus of the config.

It also measures what the boards send, because the motor boards' public API does not say how often
they report: per ID the frames per second, the DLCs seen and the spread of the intervals (from the
bus's own timestamps, so a busy host does not distort them), and per bus the load the boards put on it
plus what the daemon will send at the configured rate, against the budget (``motor_board.max_bus_load``,
by default half the bitrate; the same half for myod's boards).
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import can
import numpy as np

from drivers import protocol as proto
from drivers.motorboard import (BUS_LOAD_BUDGET, HEARTBEAT_PERIOD_S, MotorBoardOptions, Mechanics, bus_assignment,
                                motor_ids, profile_protocol)
from drivers.transport import CanTransport, open_bus
from myod.config import Config, ConfigError


HOST_KINDS = {"MotorCommand", "HostHeartbeat", "Setpoints", "Sync", "Command", "EStop"}  # what a host sends


@dataclass
class Traffic:
    """One arbitration ID's frames on one bus while scan listened."""

    frames: int = 0
    dlcs: Counter = field(default_factory=Counter)
    intervals_s: list[float] = field(default_factory=list)
    first_s: float | None = None
    last_s: float | None = None
    host: bool = False  # a host's frame (a daemon or guard running meanwhile), not a board's

    def add(self, msg: can.Message) -> None:
        self.frames += 1
        self.dlcs[msg.dlc] += 1
        t = msg.timestamp
        if t > 0 and (self.last_s is None or t >= self.last_s):  # the bus's clock; a step back is not an interval
            if self.last_s is not None:
                self.intervals_s.append(t - self.last_s)
            self.first_s = t if self.first_s is None else self.first_s
            self.last_s = t

    def per_s(self, listen_s: float) -> float:
        """Frames per second, from the bus's timestamps where there are several, else over the listen."""
        span = (self.last_s or 0.0) - (self.first_s or 0.0)
        return (len(self.intervals_s) / span) if len(self.intervals_s) >= 2 and span > 0 else self.frames / listen_s

    def bits_per_s(self, listen_s: float) -> float:
        """Worst-case bits on the wire per second, at this ID's rate and the DLCs it used."""
        mean_bits = sum(proto.frame_bits(dlc) * n for dlc, n in self.dlcs.items()) / self.frames
        return self.per_s(listen_s) * mean_bits

    def summary(self, listen_s: float) -> dict:
        ms = np.array(self.intervals_s) * 1000.0
        spread = None if len(ms) < 2 else {"p50": round(float(np.percentile(ms, 50)), 3),
                                           "p99": round(float(np.percentile(ms, 99)), 3),
                                           "max": round(float(ms.max()), 3)}
        return {"frames": self.frames, "frames_per_s": round(self.per_s(listen_s), 1), "dlc": sorted(self.dlcs),
                "interval_ms": spread, "host": self.host}

    def text(self, listen_s: float) -> str:
        spread = self.summary(listen_s)["interval_ms"]
        dlc = "/".join(map(str, sorted(self.dlcs)))
        return f"{self.per_s(listen_s):.0f}/s DLC {dlc}" + (
            f", every {spread['p50']:.1f} ms (p99 {spread['p99']:.1f}, max {spread['max']:.1f})" if spread else "")


@dataclass
class BusLoad:
    channel: str
    bitrate: float
    boards_bits_per_s: float  # what the boards sent (and strangers), measured
    host_bits_per_s: float  # what the daemon will send at the configured rate, planned
    budget: float = BUS_LOAD_BUDGET  # the largest share of the bitrate the traffic may take

    @property
    def load(self) -> float:
        return (self.boards_bits_per_s + self.host_bits_per_s) / self.bitrate

    @property
    def over_budget(self) -> bool:
        return self.load > self.budget

    def summary(self) -> dict:
        return {"channel": self.channel, "bitrate": self.bitrate,
                "boards_load": round(self.boards_bits_per_s / self.bitrate, 4),
                "daemon_load": round(self.host_bits_per_s / self.bitrate, 4), "load": round(self.load, 4),
                "budget": self.budget, "over_budget": self.over_budget}

    def text(self, rate_hz: float) -> str:
        verdict = (f"OVER the {100 * self.budget:.0f} % budget: put some motors on another bus "
                   "(backend.options.extra_buses)") if self.over_budget else f"ok (budget {100 * self.budget:.0f} %)"
        return (f"  bus {self.channel}: the boards {100 * self.boards_bits_per_s / self.bitrate:.1f} % of "
                f"{self.bitrate / 1e6:g} Mbit/s, the daemon at {rate_hz:g} Hz adds "
                f"{100 * self.host_bits_per_s / self.bitrate:.1f} %: {100 * self.load:.1f} %, {verdict}")


@dataclass
class ScanReport:
    profile: str
    channels: list[str]
    rows: list[dict] = field(default_factory=list)  # one per expected board or motor
    unknown: Counter = field(default_factory=Counter)  # arbitration id -> frames
    rejected: Counter = field(default_factory=Counter)  # reason -> frames of known IDs that did not decode
    listen_s: float = 0.0
    rate_hz: float = 0.0
    traffic: dict[tuple[str, int], Traffic] = field(default_factory=dict)  # (channel, arbitration id) -> frames
    buses: list[BusLoad] = field(default_factory=list)
    where: dict[tuple[str, int | None], tuple[str, int]] = field(default_factory=dict)  # (kind, node) -> (bus, id)

    def rates(self, *kinds: tuple[str, int | None]) -> tuple[dict, str]:
        """What these frames' traffic measured: {kind: summary} for the JSON, and a text for the row."""
        found = [(kind, self.traffic[self.where[(kind, node)]]) for kind, node in kinds if (kind, node) in self.where]
        texts: dict[str, list[str]] = {}  # frames that measured alike share one text
        for kind, traffic in found:
            texts.setdefault(traffic.text(self.listen_s), []).append(kind)
        return ({kind: t.summary(self.listen_s) for kind, t in found},
                ", ".join(f"{' and '.join(names)} {text}" for text, names in texts.items()))

    @property
    def over_budget(self) -> list[str]:
        return [bus.channel for bus in self.buses if bus.over_budget]

    def as_dict(self) -> dict:
        """The report for scripts (``myod scan --json``)."""
        return {"profile": self.profile, "listen_s": round(self.listen_s, 3), "rate_hz": self.rate_hz,
                "rows": self.rows, "missing": self.missing,
                "ids": [{"bus": bus, "id": frame_id, **t.summary(self.listen_s)}
                        for (bus, frame_id), t in sorted(self.traffic.items())],
                "buses": [bus.summary() for bus in self.buses],
                "unknown": {f"0x{i:03x}": n for i, n in sorted(self.unknown.items())},
                "rejected": dict(self.rejected)}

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
        out += [bus.text(self.rate_hz) for bus in self.buses]
        return out


def _transports(config: Config, wait_s: float) -> tuple[list[CanTransport], object]:
    """The config's buses, open; a socketcand server is waited for ``wait_s`` at most (scan: as long as it
    was asked to listen, not the daemon's bring-up time)."""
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
            transports.append(CanTransport(open_bus(interface, channel, options.bitrate, kwargs, wait_s),
                                           channel_name=channel))
    except BaseException:
        for transport in transports:
            transport.close()
        raise
    return transports, options


def scan(config: Config, listen_s: float = 2.0, transports: list[CanTransport] | None = None) -> ScanReport:
    """Listen for ``listen_s`` (heartbeats come once a second: listen at least 1.2 s) and report.
    ``transports``: the config's buses already open (tests); closed at the end either way."""
    if transports is None:
        transports, options = _transports(config, listen_s)
    else:
        options = config.backend_options()
    motor_board = options.profile == "motor-board"
    protocol = profile_protocol(config, options.motor_board or MotorBoardOptions()) if motor_board else proto.Protocol()
    latest: dict[tuple[str, int | None], dict] = {}
    report = ScanReport(options.profile, [t.channel_name for t in transports], rate_hz=config.rate_hz)
    where: dict[tuple[str, int | None], tuple[str, int]] = {}  # (kind, node) -> (bus, id), for the rows
    try:
        start = time.monotonic()
        deadline = start + listen_s
        while time.monotonic() < deadline:
            for transport in transports:
                for msg in transport.receive():
                    key = (transport.channel_name, msg.arbitration_id)
                    traffic = report.traffic.setdefault(key, Traffic())
                    traffic.add(msg)
                    try:
                        frame = protocol.decode(msg)
                    except proto.FrameError as exc:
                        if exc.reason == "unknown_id":
                            report.unknown[msg.arbitration_id] += 1
                        else:
                            report.rejected[exc.reason] += 1
                        continue
                    latest[(frame.kind, frame.node)] = frame.signals
                    traffic.host = frame.kind in HOST_KINDS
                    where[(frame.kind, frame.node)] = key
            time.sleep(0.002)
        report.listen_s = time.monotonic() - start
    finally:
        for transport in transports:
            transport.close()
    report.where = where
    report.buses = _bus_loads(config, options, protocol, report)
    if motor_board:
        _motor_rows(config, options, latest, report)
    else:
        _board_rows(config, protocol, latest, report)
    return report


def _bus_loads(config: Config, options, protocol: proto.Protocol, report: ScanReport) -> list[BusLoad]:
    """Per bus: what the boards sent (measured; a host's frames seen meanwhile left out) and what the
    daemon will send (planned from the config: the motor-board profile's duty per motor each cycle and
    its heartbeat; myod's set points per board and the Sync each cycle)."""
    rate, bits = config.rate_hz, proto.frame_bits
    host = Counter()
    if options.profile == "motor-board":
        for bus in bus_assignment(config, [b.muscles for b in options.extra_buses]):
            host[report.channels[bus]] += rate * bits(8)
        for channel in report.channels:
            host[channel] += min(rate, 1.0 / HEARTBEAT_PERIOD_S) * bits(8)
    else:
        boards = sorted({proto.board_of(m.id) for m in config.muscles})
        host[report.channels[0]] = rate * (sum(bits(protocol.message("Setpoints", b).length) for b in boards)
                                           + bits(protocol.message("Sync").length))
    boards_bits = defaultdict(float)
    for (channel, _), traffic in report.traffic.items():
        if not traffic.host:
            boards_bits[channel] += traffic.bits_per_s(report.listen_s)
    budget = (options.motor_board or MotorBoardOptions()).max_bus_load if options.profile == "motor-board" \
        else BUS_LOAD_BUDGET
    return [BusLoad(channel, float(options.bitrate), boards_bits[channel], host[channel], budget)
            for channel in report.channels]


SPRING_BELOW_ZERO_TICKS = 20  # a slack spring's reading may dither this far below its zero


def _motor_rows(config: Config, options, latest: dict, report: ScanReport) -> None:
    board_options = options.motor_board or MotorBoardOptions()
    mechanics = Mechanics(board_options, config.muscle_names)
    n = len(config.muscles)
    counts = mechanics.host_counts(np.array([latest.get(("MotorStatus", k), {}).get("Position", 0) for k in range(n)],
                                            dtype=float))
    ticks = mechanics.host_ticks(np.array([latest.get(("MotorAux", k), {}).get("Spring", 0) for k in range(n)],
                                          dtype=float))
    metres, springs, forces = mechanics.position_m(counts), mechanics.spring_m(ticks), mechanics.force_n(ticks)
    for k, (muscle, ids) in enumerate(zip(config.muscles, motor_ids(config, board_options))):
        status, aux = latest.get(("MotorStatus", k)), latest.get(("MotorAux", k))
        details = []
        if status is not None:
            details.append(f"encoder {int(status['Position'])} counts ({1000 * metres[k]:+.1f} mm), "
                           f"omega {status['Omega']:.2f} counts/ms")
        if aux is not None:
            force = f", {forces[k]:.1f} N" if k in forces else ""  # from motor_board.spring_force_poly
            details.append(f"current {int(aux['Current'])} mA, spring {int(aux['Spring'])} ticks "
                           f"({1000 * springs[k]:.1f} mm{force})")
            if ticks[k] < -SPRING_BELOW_ZERO_TICKS:  # the host reads it as slack, for ever
                details.append(f"spring below its zero ({int(ticks[k])} ticks as the host counts them): the strip "
                               "counts the other way or from another zero (motor_board.spring_sign, "
                               "spring_offset_ticks)")
        if status is None or aux is None:
            details.append("silent: " + " and ".join(f"0x{i:03x}" for i, seen in
                                                     ((ids.status, status), (ids.status + 1, aux)) if seen is None))
        rates, text = report.rates(("MotorStatus", k), ("MotorAux", k))
        if text:
            details.append(text)
        report.rows.append({"name": muscle.name, "ids": f"cmd 0x{ids.command:03x} st 0x{ids.status:03x}",
                            "answered": status is not None and aux is not None, "details": "; ".join(details),
                            "rates": rates, **({"spring_force_n": round(forces[k], 2)}
                                               if aux is not None and k in forces else {})})


def _board_rows(config: Config, protocol: proto.Protocol, latest: dict, report: ScanReport) -> None:
    for board in sorted({proto.board_of(m.id) for m in config.muscles}):
        heartbeat = latest.get(("Heartbeat", board))
        details = "no heartbeat" if heartbeat is None else (
            f"state {proto.STATE_NAMES.get(int(heartbeat['State']), heartbeat['State'])}, "
            f"latched {', '.join(proto.latched_names(int(heartbeat['LatchedFaults']))) or 'none'}, "
            f"up {heartbeat['Uptime']:.1f} s")
        frame_id = protocol.message("Heartbeat", board).frame_id
        rates, text = report.rates(("Heartbeat", board), ("Aux", board))
        report.rows.append({"name": f"board {board}", "ids": f"heartbeat 0x{frame_id:03x}",
                            "answered": heartbeat is not None, "details": details + (f"; {text}" if text else ""),
                            "rates": rates})
    for muscle in config.muscles:
        status = latest.get(("Status", muscle.id))
        details = "silent" if status is None else (f"position {status['Position']:+.2f} mm, spring "
                                                   f"{status['Spring']:.2f} mm, faults {int(status['Faults'])}")
        frame_id = protocol.message("Status", muscle.id).frame_id
        rates, text = report.rates(("Status", muscle.id))
        report.rows.append({"name": muscle.name, "ids": f"status 0x{frame_id:03x}",
                            "answered": status is not None, "details": details + (f"; {text}" if text else ""),
                            "rates": rates})
