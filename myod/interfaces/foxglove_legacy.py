"""A second Foxglove port for clients that offer only the protocol's older name, ``foxglove.websocket.v1``.

The Foxglove SDK's server accepts the subprotocol ``foxglove.sdk.v1`` alone and answers any other with HTTP 400.
The protocol under both names is the same (Foxglove says so; Lichtblick and Flora added the new name beside the
old one and changed nothing else), but clients that predate the rename offer only the old one:
``@foxglove/ws-protocol``'s ``FoxgloveClient`` as it ships (0.8), Lichtblick before its support for the new
name, ``roslibjs-foxglove``. For them this bridge listens on ``foxglove.legacy_port``: it renames the subprotocol
in the WebSocket handshake (the request's to the new name, the answer's back) and then passes the bytes through
untouched, both ways. The SDK server does everything else; clients that speak the new name do not pass here.
"""

from __future__ import annotations

import logging
import re
import socket
import threading

log = logging.getLogger(__name__)

OLD, NEW = b"foxglove.websocket.v1", b"foxglove.sdk.v1"
MAX_HEADER = 16 * 1024  # an HTTP upgrade request or answer longer than this is not one
HANDSHAKE_S = 10.0
MAX_CLIENTS = 32
_PROTOCOL_LINE = re.compile(rb"(?im)^sec-websocket-protocol:[^\r\n]*")


def _named(name: bytes) -> re.Pattern:
    return re.compile(rb"(?<![\w.])" + re.escape(name) + rb"(?![\w.])")


def renamed(header: bytes, old: bytes, new: bytes) -> bytes:
    """``header`` (an HTTP request or answer, up to its blank line) with ``old`` as a subprotocol named ``new``
    in its Sec-WebSocket-Protocol lines; nothing else in it changes."""
    return _PROTOCOL_LINE.sub(lambda line: _named(old).sub(new, line[0]), header)


def offers(header: bytes, name: bytes) -> bool:
    return any(_named(name).search(line) for line in _PROTOCOL_LINE.findall(header))


def _read_header(conn: socket.socket) -> tuple[bytes, bytes]:
    """(the header up to and with its blank line, what came after it); ConnectionError if none comes."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = conn.recv(4096)
        if not chunk or len(data) + len(chunk) > MAX_HEADER:
            raise ConnectionError("no HTTP header")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


class LegacySubprotocolBridge:
    """Listens on ``host:port``; each client is joined to the SDK server at ``upstream``."""

    def __init__(self, host: str, port: int, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self._listener = socket.create_server((host, port))
        self.port = self._listener.getsockname()[1]
        self._clients = threading.BoundedSemaphore(MAX_CLIENTS)
        self._stop = threading.Event()
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, name="foxglove-legacy", daemon=True).start()

    def _accept(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if not self._clients.acquire(blocking=False):
                log.warning("Foxglove legacy port: more than %d clients, one refused", MAX_CLIENTS)
                conn.close()
                continue
            threading.Thread(target=self._serve, args=(conn,), name="foxglove-legacy-client", daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        upstream = None
        try:
            client.settimeout(HANDSHAKE_S)
            request, rest = _read_header(client)
            old_only = not offers(request, NEW)  # (a client that offers the new name passes as it is)
            upstream = socket.create_connection(self.upstream, timeout=HANDSHAKE_S)
            upstream.sendall((renamed(request, OLD, NEW) if old_only else request) + rest)
            answer, rest = _read_header(upstream)
            client.sendall((renamed(answer, NEW, OLD) if old_only else answer) + rest)
            client.settimeout(None)
            upstream.settimeout(None)
            with self._lock:
                self._open.update((client, upstream))
            back = threading.Thread(target=_pipe, args=(upstream, client), daemon=True)
            back.start()
            _pipe(client, upstream)
            back.join()
        except OSError as exc:  # (ConnectionError, a timeout): this client only
            log.debug("Foxglove legacy port: a client's handshake failed: %s", exc)
        finally:
            with self._lock:
                self._open.difference_update((client, upstream))
            for conn in (client, upstream):
                if conn is not None:
                    conn.close()
            self._clients.release()

    def stop(self) -> None:
        self._stop.set()
        self._listener.close()
        with self._lock:
            for conn in self._open:
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


def _pipe(source: socket.socket, sink: socket.socket) -> None:
    """Bytes from ``source`` to ``sink`` until either end closes; then both directions end."""
    try:
        while chunk := source.recv(65536):
            sink.sendall(chunk)
    except OSError:
        pass
    for conn in (source, sink):
        try:
            conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
