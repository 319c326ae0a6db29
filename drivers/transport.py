"""One CAN bus as a driver sees it, whatever protocol the boards on it speak.

Kept apart from the protocols (as moteus keeps its transport apart from its commands): sending never
blocks and never raises, receiving never waits, every error is counted by reason and logged at a bounded
rate, error frames are counted (bus-off remembered), the traffic can be logged in any python-can format,
and a link that fails as a whole is remembered as ``lost``. Both board profiles (myod's own protocol,
``drivers.can_backend``; the Myorobotics motor boards' API, ``drivers.motorboard``) use it.
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Iterator

import can

log = logging.getLogger(__name__)

CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit (linux/can/error.h)
MAX_FRAMES_PER_READ = 2000  # bounds a drain even on a flooded bus
RECV_ERRORS_LOST = 200  # receive attempts failing in a row, none between them answered: the link is gone
_GONE = {errno.EBADF, errno.ENODEV, errno.ENXIO, errno.ENOTCONN, errno.ESHUTDOWN}


class RateLimitedLog:
    """First occurrence of each reason logged at WARNING, then every ``every``-th: a flooded bus
    must not flood the journal."""

    def __init__(self, every: int = 1000) -> None:
        self.every = every
        self.counts: Counter[str] = Counter()

    def __call__(self, reason: str, message: str, *args: object) -> None:
        self.counts[reason] += 1
        n = self.counts[reason]
        if n == 1 or n % self.every == 0:
            log.warning(message + " (%d so far)", *args, n)


def link_failure(exc: BaseException | None) -> bool:
    """True when an error means the link itself is gone (a socket reset or closed by the other side, the
    adapter unplugged), raised directly or as the cause python-can wrapped. ENOBUFS (transmit queue full)
    or ENETDOWN (the interface set down: it may come back) are not: they are counted, and the stale data
    they lead to trips the watchdog."""
    while exc is not None:
        if isinstance(exc, ConnectionError) or (isinstance(exc, OSError) and exc.errno in _GONE):
            return True
        exc = exc.__cause__
    return False


def short_error(exc: BaseException) -> str:
    """The error's first line, without the traceback python-can puts into some messages."""
    text = str(exc).split("Traceback", 1)[0].strip()
    return (text.splitlines() or [type(exc).__name__])[0][:200]


class Waiting:
    """A bounded wait that says, at most once a second, what it still waits for (boards powered after
    the PC: the journal shows which, and for how long, without a line per attempt)."""

    def __init__(self, timeout_s: float, every_s: float = 1.0) -> None:
        self.start = time.monotonic()
        self.timeout_s, self.every_s = timeout_s, every_s
        self._next = self.start + every_s

    @property
    def expired(self) -> bool:
        return time.monotonic() - self.start > self.timeout_s

    def report(self, missing: str) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.every_s
            log.info("waiting for %s (%.0f s of at most %g s)", missing, now - self.start, self.timeout_s)


def wait_for_server(host: str, port: int, timeout_s: float) -> None:
    """Wait until a TCP server accepts on host:port: quietly (one line a second), for at most ``timeout_s``.
    Raises ConnectionError naming the address. Signals still reach the caller (no blocking call is long)."""
    deadline = time.monotonic() + timeout_s
    next_line = time.monotonic()
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError as exc:
            reason = exc.strerror or str(exc)
        now = time.monotonic()
        if now >= deadline:
            raise ConnectionError(f"no CAN server (socketcand) at {host}:{port} within {timeout_s:g} s: {reason}; "
                                  "start it (myod sim --listen HOST:PORT for the virtual arm, socketcand where the "
                                  "boards are) or set backend.options.bus_kwargs host and port")
        if now >= next_line:
            log.info("waiting for the CAN server (socketcand) at %s:%d: %s", host, port, reason)
            next_line = now + 1.0
        time.sleep(min(0.1, max(0.0, deadline - now)))


def socketcan_problem(channel: str, bitrate: int = 1_000_000, net_devices: Path = Path("/sys/class/net")) -> str | None:
    """Why ``channel`` cannot be opened as SocketCAN on this machine, in words that say what to do; None when
    nothing stands in the way (the kernel has CAN, the interface exists and is up)."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        return ("this machine's kernel has no SocketCAN (no CAN address family): load it (sudo modprobe can_raw, "
                "and your adapter's driver, e.g. gs_usb or peak_usb), or reach the boards over TCP "
                "(backend.options.interface: socketcand)")
    net = net_devices / channel
    if not net.exists():
        return (f"there is no network interface {channel} here (ip -details link show type can lists the CAN ones): "
                f"plug the adapter in, or set backend.options.channel")
    state = (net / "operstate").read_text().strip() if (net / "operstate").exists() else "unknown"
    if state == "down":
        return f"{channel} is down: sudo ip link set {channel} up type can bitrate {bitrate}"
    return None


def open_bus(interface: str, channel: str, bitrate: int, bus_kwargs: dict, wait_s: float) -> can.BusABC:
    """A python-can bus, or ConnectionError saying why not. A socketcand server is waited for (up to
    ``wait_s``): python-can's own client retries in a tight loop for 10 s, logging every attempt."""
    kwargs = dict(bus_kwargs)
    if interface == "socketcand":
        wait_for_server(kwargs.get("host", "127.0.0.1"), int(kwargs.get("port", 29536)), wait_s)
    elif interface != "virtual":
        kwargs.setdefault("bitrate", bitrate)
    try:
        if interface == "socketcand":  # myod's client: whole reads, no warning per split frame
            from drivers.socketcand_client import SocketcandBus

            return SocketcandBus(channel, **kwargs)
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError) as exc:
        why = socketcan_problem(channel, bitrate) if interface == "socketcan" else None
        raise ConnectionError(f"cannot open CAN interface {interface} {channel}: {why or exc}") from None


class CanTransport:
    def __init__(self, bus: can.BusABC, *, channel_name: str = "can0", can_log: str | None = None,
                 lost_means: str = "the boards are on their own", clock: Callable[[], float] | None = None) -> None:
        """``clock``: the time frames are logged at (a simulator's: SIM_EPOCH_S + simulated time); None: the
        wall clock for sent frames and the bus's own timestamps for received ones."""
        self.bus = bus
        self.channel_name = channel_name  # both directions appear under this channel in traffic logs
        self._clock = clock
        self.counters: Counter[str] = Counter()
        self.received_frames = 0  # data frames received (tools/bench.py: the cost per frame)
        self.warn = RateLimitedLog()
        self.bus_off = False
        self.lost: str | None = None  # why the link is gone, once it is
        self._lost_means = lost_means
        self._recv_errors_in_a_row = 0
        self._logger: can.Listener | None = can.Logger(can_log) if can_log else None

    def send(self, msg: can.Message) -> bool:
        """Queue a frame; False if it could not be (counted, logged at a bounded rate, never raised)."""
        return self.send_many([msg])

    def send_many(self, msgs: list[can.Message]) -> bool:
        """Queue frames in order: a bus that can take them in one write (``send_many``, as myod's socketcand
        client does: one system call and one TCP segment, not one per frame) gets them so, any other one
        by one. False if any could not be sent (counted, logged at a bounded rate, never raised)."""
        if self.lost is not None:
            return False
        try:
            if len(msgs) > 1 and hasattr(self.bus, "send_many"):
                self.bus.send_many(msgs)
            else:
                for msg in msgs:
                    self.bus.send(msg, timeout=0)
        except (can.CanError, OSError) as exc:  # e.g. ENOBUFS, "Transmit buffer full": drop, count, carry on
            if link_failure(exc):  # ... unless the link itself is gone
                self._lose(f"send: {short_error(exc)}")
                return False
            self.counters["send_errors"] += 1
            self.warn("send_error", "CAN send failed: %s", short_error(exc))
            return False
        if self._logger is not None:
            for msg in msgs:
                self._log(msg, rx=False)
        return True

    def _log(self, msg: can.Message, *, rx: bool) -> None:
        """A copy of the frame into the traffic log, on this bus's one channel name, at the log's clock."""
        stamp = self._clock() if self._clock is not None else (msg.timestamp if rx else time.time())
        self._logger.on_message_received(can.Message(
            timestamp=stamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_error_frame=msg.is_error_frame, is_remote_frame=msg.is_remote_frame, dlc=msg.dlc,
            data=msg.data, is_rx=rx, channel=self.channel_name))

    def receive(self) -> Iterator[can.Message]:
        """Every data frame waiting now (at most MAX_FRAMES_PER_READ), without waiting. Error frames are
        counted here (bus-off remembered) and not yielded."""
        for _ in range(MAX_FRAMES_PER_READ):
            if self.lost is not None:
                return
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError) as exc:
                self._recv_errors_in_a_row += 1
                if link_failure(exc) or self._recv_errors_in_a_row >= RECV_ERRORS_LOST:
                    self._lose(f"receive: {short_error(exc)}" + (f" ({self._recv_errors_in_a_row} times in a row)"
                                                                 if self._recv_errors_in_a_row > 1 else ""))
                    return
                self.counters["recv_errors"] += 1
                self.warn("recv_error", "CAN receive failed: %s", short_error(exc))
                return
            self._recv_errors_in_a_row = 0
            if msg is None:
                return
            if self._logger is not None:
                self._log(msg, rx=True)
            if msg.is_error_frame:
                self.counters["error_frames"] += 1
                if msg.arbitration_id & CAN_ERR_BUSOFF and not self.bus_off:
                    self.bus_off = True
                    log.error("CAN bus-off reported by the controller: no frame reaches the boards")
                continue
            self.received_frames += 1
            yield msg

    def frames(self, protocol, rejected: Callable | None = None) -> Iterator:
        """What ``receive`` yields, decoded by ``protocol`` (a ``drivers.protocol.Protocol``); frames it
        rejects are counted by reason and logged at a bounded rate, never yielded; ``rejected(error)``
        hears of each (the motor-board profile latches the motor whose frame it was)."""
        from drivers.protocol import FrameError

        for msg in self.receive():
            try:
                yield protocol.decode(msg)
            except FrameError as exc:
                self.counters[exc.reason] += 1
                self.warn(exc.reason, "rejected CAN frame: %s", exc)
                if rejected is not None:
                    rejected(exc)

    def _lose(self, what: str) -> None:
        self.lost = f"robot link lost ({what} on {self.channel_name}): {self._lost_means}"
        log.error("%s", self.lost)

    def close(self) -> None:
        try:
            if self._logger is not None:
                self._logger.stop()
        finally:
            self.bus.shutdown()
