"""A client for a CAN bus served over TCP in socketcand's raw mode (``myod sim``, or a real socketcand), as a
python-can bus: what myod's tools open for ``interface: socketcand``.

Why not python-can's own ``socketcand`` interface: it reads 1 KB at a time and parses each frame out of a
string it slices anew per frame, and it logs a warning ("Got incomplete message") every time a read ends
inside a frame, which on a busy bus is most reads (about 900 lines in 10 s at 100 Hz; boards reporting at
1 kHz made the parser the daemon's main cost). This one reads whatever is waiting (up to 64 KB), parses
every complete frame in it with one regular expression and keeps the incomplete tail for the next read,
silently. Frames are the same ``can.Message`` objects, timestamped by the server; answers such as
``< ok >`` are skipped, a frame it cannot read (an odd or too long payload) or text without an end is
counted in ``ignored``, never acted on.
"""

from __future__ import annotations

import re
import select
import socket
from collections import deque

import can

_FRAME = re.compile(rb"<\s*(frame|error)\s+([0-9A-Fa-f]+)\s+(\d+(?:\.\d*)?)\s*([0-9A-Fa-f]*)\s*>")
MAX_PENDING = 4096  # bytes without a closing ">": not socketcand, dropped
HANDSHAKE_S = 5.0


def _send_text(msg: can.Message) -> str:
    can_id = f"{msg.arbitration_id & 0x1FFFFFFF:08X}" if msg.is_extended_id else f"{msg.arbitration_id & 0x7FF:03X}"
    return f"< send {can_id} {msg.dlc:X} {' '.join(f'{b:02X}' for b in bytes(msg.data)[:msg.dlc])} >"


class SocketcandBus(can.BusABC):
    def __init__(self, channel: str, host: str = "127.0.0.1", port: int = 29536, tcp_tune: bool = False,
                 can_filters=None, **kwargs) -> None:  # noqa: ANN001, ANN003 - python-can's signature
        """Connect, say which bus (``< open channel >``) and switch to raw mode; a server that does not
        answer as socketcand does within HANDSHAKE_S raises ``can.CanError`` saying what came instead."""
        self._sock = socket.create_connection((host, int(port)), timeout=HANDSHAKE_S)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._quickack = bool(tcp_tune) and hasattr(socket, "TCP_QUICKACK")
        self.channel = channel
        self._pending = b""
        self._frames: deque[can.Message] = deque()
        self.ignored = 0  # bytes that were not a frame (answers, garbage)
        try:
            self._expect(b"< hi >")
            self._sock.sendall(f"< open {channel} >".encode("ascii"))
            self._expect(b"< ok >")
            self._sock.sendall(b"< rawmode >")
            self._expect(b"< ok >")
        except (OSError, can.CanError):
            self._sock.close()
            raise
        self._sock.settimeout(None)
        self.channel_info = f"socketcand on {channel}@{host}:{port}"
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _expect(self, token: bytes) -> None:
        """Read until ``token`` has come; what follows it stays for the frames."""
        while token not in self._pending:
            chunk = self._sock.recv(4096)
            if not chunk:
                raise can.CanError(f"the socketcand server closed the connection before {token.decode()}")
            self._pending += chunk
            if len(self._pending) > MAX_PENDING:
                raise can.CanError(f"expected {token.decode()} from the socketcand server, got "
                                   f"{self._pending[:60]!r}")
        self._pending = self._pending.split(token, 1)[1]

    def _recv_internal(self, timeout: float | None):  # noqa: ANN202 - python-can's contract
        if not self._frames:
            self._read(timeout)
        return (self._frames.popleft() if self._frames else None), False

    def _read(self, timeout: float | None) -> None:
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return
            chunk = self._sock.recv(65536)
        except OSError as exc:
            raise can.CanError(f"Failed to receive: {exc}") from exc
        if not chunk:
            raise can.CanError("Failed to receive: the socketcand server closed the connection") from \
                ConnectionResetError("closed by the server")
        if self._quickack:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        self._parse(self._pending + chunk)

    def _parse(self, data: bytes) -> None:
        end = data.rfind(b">") + 1
        complete, self._pending = data[:end], data[end:]
        if len(self._pending) > MAX_PENDING:
            self.ignored += 1
            self._pending = b""
        for match in _FRAME.finditer(complete):
            kind, can_id, stamp, payload = match.groups()
            data_bytes = bytes.fromhex(payload.decode("ascii")) if len(payload) % 2 == 0 else None
            if data_bytes is None or len(data_bytes) > 8:
                self.ignored += 1
                continue
            error = kind == b"error"
            self._frames.append(can.Message(
                timestamp=float(stamp), arbitration_id=int(can_id, 16) & 0x1FFFFFFF, is_extended_id=len(can_id) != 3,
                is_error_frame=error, data=data_bytes if not error else b"\x00", is_rx=True, channel=self.channel))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_many([msg])

    def send_many(self, msgs: list[can.Message]) -> None:
        """Frames in order, in one write."""
        text = "".join(map(_send_text, msgs))
        try:
            self._sock.sendall(text.encode("ascii"))
        except OSError as exc:
            raise can.CanError(f"Failed to send: {exc}") from exc
        if self._quickack:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
