"""A small socketcand server: a python-can bus served over TCP, for python-can's stock ``socketcand``
interface on the other end.

This is how the virtual arm's boards are reached from another process where there is no SocketCAN
(vcan needs kernel support). Only the rawmode subset that python-can's client uses is spoken:
``< hi >``, ``< open CHANNEL >``, ``< rawmode >``, then ``< send ID DLC B0 B1 .. >`` from the client and
``< frame ID SEC.USEC HEX >`` to it. Every client gets its own bus on a shared virtual channel, so
clients and the boards see each other's frames as on a real bus. Bind to 127.0.0.1 unless you mean it.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time

import can

log = logging.getLogger(__name__)

MAX_LINE = 256  # bytes: the longest valid "< send ... >" is about 40; anything longer is garbage
MAX_FRAMES_PER_WRITE = 64  # frames to a client in one write, at most (about 2.5 KB)
_SEND = re.compile(r"<\s*send\s+([0-9A-Fa-f]+)\s+([0-9A-Fa-f]+)((?:\s+[0-9A-Fa-f]{1,2})*)\s*>")


def frame_text(msg: can.Message) -> str:
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {msg.timestamp:.6f} {bytes(msg.data).hex().upper()} >"


def parse_send(text: str) -> can.Message | None:
    match = _SEND.fullmatch(text.strip())
    if match is None:
        return None
    can_id, dlc = int(match[1], 16), int(match[2], 16)
    data = bytes(int(b, 16) for b in match[3].split())
    if dlc != len(data) or dlc > 8:
        return None
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=len(match[1]) > 3)


class LineSplitter:
    """``< ... >`` elements out of a byte stream, in time linear in its length: each byte is looked at
    once, and an element longer than ``MAX_LINE`` is dropped as it grows (a client sending megabytes
    without a ``>`` costs nothing but the bytes)."""

    def __init__(self, max_line: int = MAX_LINE) -> None:
        self.max_line = max_line
        self._buffer = bytearray()
        self._inside = False
        self.rejected = 0  # elements dropped or unparsable (counted by the caller too)

    def feed(self, chunk: bytes) -> list[str]:
        elements = []
        for part in re_split_keep(chunk):
            if part == b"<":
                if self._inside and self._buffer:
                    self.rejected += 1  # a new element began before the old one ended
                self._buffer.clear()
                self._buffer += part
                self._inside = True
            elif part == b">":
                if self._inside:
                    self._buffer += part
                    elements.append(self._buffer.decode("ascii", "replace"))
                self._buffer.clear()
                self._inside = False
            elif self._inside:
                if len(self._buffer) + len(part) > self.max_line:
                    self.rejected += 1
                    self._buffer.clear()
                    self._inside = False
                else:
                    self._buffer += part
        return elements


_DELIMITERS = re.compile(rb"([<>])")


def re_split_keep(chunk: bytes) -> list[bytes]:
    """The chunk split at "<" and ">", which are kept as parts of their own."""
    return [part for part in _DELIMITERS.split(chunk) if part]


class SocketcandServer:
    def __init__(self, virtual_channel: str, host: str = "127.0.0.1", port: int = 29536,
                 bus_name: str = "can0") -> None:
        self.virtual_channel = virtual_channel
        self.bus_name = bus_name
        self._listener = socket.create_server((host, port), reuse_port=False)
        self.address = self._listener.getsockname()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        thread = threading.Thread(target=self._accept, name="socketcand-accept", daemon=True)
        thread.start()
        self._threads.append(thread)

    def stop(self) -> None:
        self._stop.set()
        self._listener.close()

    def _accept(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, peer = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            thread = threading.Thread(target=self._serve, args=(conn, peer), name=f"socketcand-{peer[1]}",
                                      daemon=True)
            thread.start()
            self._threads.append(thread)

    @staticmethod
    def _expect(conn: socket.socket, pattern: str) -> str | None:
        text = conn.recv(256).decode("ascii", "replace").strip()
        return text if re.fullmatch(pattern, text) else None

    def _serve(self, conn: socket.socket, peer: tuple) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            conn.sendall(b"< hi >")
            opened = self._expect(conn, r"<\s*open\s+(\S+)\s*>")
            if opened is None or opened.split()[2] != self.bus_name:
                conn.sendall(f"< error unknown bus, serving {self.bus_name} >".encode())
                conn.close()
                return
            conn.sendall(b"< ok >")
            if self._expect(conn, r"<\s*rawmode\s*>") is None:
                conn.sendall(b"< error only rawmode is served >")
                conn.close()
                return
            conn.sendall(b"< ok >")
        except OSError:
            conn.close()
            return
        log.info("socketcand client %s:%d on %s", peer[0], peer[1], self.bus_name)
        bus = can.Bus(interface="virtual", channel=self.virtual_channel, receive_own_messages=False)
        done = threading.Event()
        forward = threading.Thread(target=self._to_client, args=(conn, bus, done), daemon=True)
        time.sleep(0.05)  # the client reads "< ok >" on its own; do not glue a frame to it
        forward.start()
        try:
            self._from_client(conn, bus)
        finally:
            done.set()
            forward.join(timeout=1.0)
            bus.shutdown()
            conn.close()
            log.info("socketcand client %s:%d left", peer[0], peer[1])

    def _from_client(self, conn: socket.socket, bus: can.BusABC) -> None:
        splitter = LineSplitter()
        conn.settimeout(0.2)
        while not self._stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            for text in splitter.feed(chunk):
                msg = parse_send(text)
                if msg is None:
                    splitter.rejected += 1
                    if splitter.rejected in (1, 10, 100) or splitter.rejected % 1000 == 0:
                        log.warning("socketcand: ignoring %r (%d so far)", text[:80], splitter.rejected)
                    continue
                bus.send(msg)

    def _to_client(self, conn: socket.socket, bus: can.BusABC, done: threading.Event) -> None:
        while not done.is_set() and not self._stop.is_set():
            msg = bus.recv(timeout=0.1)
            if msg is None:
                continue
            # Whatever else is waiting goes in the same write: one system call and TCP segment for a
            # burst (11 boards report together) instead of one per frame, and no frame waits for it.
            waiting = [msg]
            while len(waiting) < MAX_FRAMES_PER_WRITE and (more := bus.recv(timeout=0)) is not None:
                waiting.append(more)
            try:
                conn.sendall("".join(map(frame_text, waiting)).encode("ascii"))
            except OSError:
                return
