"""The systemd notify protocol, spoken by the daemon itself (no libsystemd): one datagram per message to
$NOTIFY_SOCKET (a leading '@' means the abstract namespace). Silent when not run by systemd.

READY=1 once the backend and Zenoh are up, STATUS= with the safety state, WATCHDOG=1 from the control
loop itself (so a stalled loop stops the pings and systemd restarts the service), STOPPING=1 on stop.
"""

from __future__ import annotations

import logging
import os
import socket
import time

log = logging.getLogger(__name__)


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET", "")
        self.address = ("\0" + path[1:]) if path.startswith("@") else path
        self.enabled = bool(path)
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        watchdog_for_us = usec is not None and (pid is None or pid == str(os.getpid()))
        # Ping at half the timeout, as sd_watchdog_enabled(3) recommends.
        self.watchdog_interval_s = int(usec) / 2e6 if watchdog_for_us and usec.isdigit() and int(usec) > 0 else None
        self._socket: socket.socket | None = None
        self._last_ping = float("-inf")
        self._status = ""
        self.errors = 0
        if self.enabled:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._socket.setblocking(False)

    def send(self, *lines: str) -> None:
        if self._socket is None:
            return
        try:
            self._socket.sendto("\n".join(lines).encode(), self.address)
        except OSError as exc:  # never let systemd's socket stop the robot
            self.errors += 1
            if self.errors == 1:
                log.warning("cannot notify systemd at %r: %s", self.address, exc)

    def ready(self, status: str) -> None:
        self._status = status
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        if status != self._status:
            self._status = status
            self.send(f"STATUS={status}")

    def tick(self, now: float | None = None) -> None:
        """Called every control cycle: a watchdog ping when due."""
        if self.watchdog_interval_s is None:
            return
        now = time.monotonic() if now is None else now
        if now - self._last_ping >= self.watchdog_interval_s:
            self._last_ping = now
            self.send("WATCHDOG=1")

    def stopping(self, status: str = "stopping: ramping to the safe posture") -> None:
        self.send("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
