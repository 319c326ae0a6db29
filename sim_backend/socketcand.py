"""A small socketcand server: a python-can bus served over TCP, for python-can's stock ``socketcand``
interface on the other end.

This is how the virtual arm's boards are reached from another process where there is no SocketCAN
(vcan needs kernel support). Only the rawmode subset that python-can's client uses is spoken:
``< hi >``, ``< open CHANNEL >``, ``< rawmode >``, then ``< send ID DLC B0 B1 .. >`` from the client and
``< frame ID SEC.USEC HEX >`` to it. Every client gets its own bus on a shared virtual channel, so
clients and the boards see each other's frames as on a real bus; what the boards send (``boards_bus``)
goes to every client's socket directly. Bind to 127.0.0.1 unless you mean it.
"""

from __future__ import annotations

import logging
import re
import select
import socket
import threading
import time

import can

log = logging.getLogger(__name__)

MAX_LINE = 256  # bytes: the longest valid "< send ... >" is about 40; anything longer is garbage
MAX_FRAMES_PER_WRITE = 64  # frames to a client in one write, at most (about 2.5 KB)
MAX_BACKLOG = 256 * 1024  # bytes kept for a client that does not read; its frames beyond are dropped
_SEND = re.compile(r"<\s*send\s+([0-9A-Fa-f]+)\s+([0-9A-Fa-f]+)((?:\s+[0-9A-Fa-f]{1,2})*)\s*>")


def frame_text(msg: can.Message, stamp: float | None = None) -> str:
    """The frame as socketcand sends it, timestamped ``stamp`` (default: the message's own)."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {msg.timestamp if stamp is None else stamp:.6f} {bytes(msg.data).hex().upper()} >"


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


class _Client:
    """A connected client's way out. Frames leave without blocking whoever sends them: the boards' tick
    must never wait for a client that stopped reading (a SIGSTOPped daemon, a dead peer). For a client that
    does not read, at most MAX_BACKLOG bytes wait; frames beyond are dropped whole and counted, as a full
    transmit queue drops them, so what it reads later is still whole frames."""

    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn  # non-blocking
        self.dropped = 0
        self.gone = False
        self._backlog = bytearray()
        self._lock = threading.Lock()  # the boards' thread and this client's forwarding thread both write

    def write(self, data: bytes) -> None:
        """Queue ``data`` and send as much of the queue as the socket takes now (``b""``: just flush)."""
        with self._lock:
            if self.gone:
                return
            if len(self._backlog) + len(data) > MAX_BACKLOG:
                self.dropped += 1
            else:
                self._backlog += data
            while self._backlog:
                try:
                    sent = self.conn.send(self._backlog)
                except BlockingIOError:
                    return
                except OSError:
                    self.gone = True
                    self._backlog.clear()
                    return
                del self._backlog[:sent]


class BoardsBus(can.BusABC):
    """The boards' side of a served bus. What they send goes straight to every client's socket, from the
    sender's own thread, one write per call (``send_many``: a tick's status frames together): handing
    each frame to a thread per client cost a third of a core and half a millisecond of delay with 11
    boards reporting at 1 kHz. What the clients send is read from the shared virtual channel."""

    def __init__(self, server: "SocketcandServer") -> None:
        self._server = server
        self._bus = can.Bus(interface="virtual", channel=server.virtual_channel, receive_own_messages=False)
        super().__init__(channel=server.virtual_channel)

    def _recv_internal(self, timeout: float | None):  # noqa: ANN202 - python-can's contract
        return self._bus.recv(timeout), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._server.broadcast([msg])

    def send_many(self, msgs: list[can.Message]) -> None:
        self._server.broadcast(msgs)

    def shutdown(self) -> None:
        super().shutdown()
        self._bus.shutdown()


class SocketcandServer:
    def __init__(self, virtual_channel: str, host: str = "127.0.0.1", port: int = 29536,
                 bus_name: str = "can0") -> None:
        self.virtual_channel = virtual_channel
        self.bus_name = bus_name
        self._listener = socket.create_server((host, port), reuse_port=False)
        self.address = self._listener.getsockname()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clients: list[_Client] = []
        self._clients_lock = threading.Lock()

    def boards_bus(self) -> BoardsBus:
        """A bus for the boards' side: see ``BoardsBus``."""
        return BoardsBus(self)

    def broadcast(self, msgs: list[can.Message]) -> None:
        """Frames from the boards to every client, timestamped now, in one write each."""
        stamp = time.time()
        data = "".join(frame_text(msg, stamp) for msg in msgs).encode("ascii")
        with self._clients_lock:
            clients = list(self._clients)
        for client in clients:
            client.write(data)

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
        time.sleep(0.05)  # the client reads "< ok >" on its own; do not glue a frame to it
        conn.setblocking(False)
        client = _Client(conn)
        forward = threading.Thread(target=self._to_client, args=(client, bus, done), daemon=True)
        forward.start()
        with self._clients_lock:
            self._clients.append(client)
        try:
            self._from_client(conn, bus)
        finally:
            with self._clients_lock:
                self._clients.remove(client)
            done.set()
            forward.join(timeout=1.0)
            bus.shutdown()
            conn.close()
            log.info("socketcand client %s:%d left%s", peer[0], peer[1],
                     f" ({client.dropped} writes dropped: it did not read)" if client.dropped else "")

    def _from_client(self, conn: socket.socket, bus: can.BusABC) -> None:
        splitter = LineSplitter()
        while not self._stop.is_set():
            try:
                if not select.select([conn], [], [], 0.2)[0]:
                    continue
                chunk = conn.recv(4096)
            except BlockingIOError:
                continue
            except (OSError, ValueError):  # (ValueError: select on a socket closed meanwhile)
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

    def _to_client(self, client: _Client, bus: can.BusABC, done: threading.Event) -> None:
        """Other clients' frames (a guard sees the daemon's commands): whatever is waiting in one write."""
        while not done.is_set() and not self._stop.is_set() and not client.gone:
            msg = bus.recv(timeout=0.1)
            if msg is None:
                client.write(b"")  # what a full socket held back
                continue
            waiting = [msg]
            while len(waiting) < MAX_FRAMES_PER_WRITE and (more := bus.recv(timeout=0)) is not None:
                waiting.append(more)
            client.write("".join(map(frame_text, waiting)).encode("ascii"))
