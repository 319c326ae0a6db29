"""Logging set-up: timestamps for a terminal, syslog priority prefixes and no timestamps under systemd
(journald adds its own and reads "<N>" prefixes on stderr as the message's level).

Writing is kept off the control loop: records go through a queue to a thread of their own, so a slow
terminal or journal never stalls a cycle. Libraries that repeat themselves (python-can's socketcand
client warns on every split TCP segment) are rate limited: a message of the same shape at most once
per ``RepeatFilter.every_s``, then a count of what was held back.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import os
import queue
import re
import sys
import time

PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}
_listener: logging.handlers.QueueListener | None = None
# Libraries whose INFO says nothing to an operator: PyOpenGL (under myod render) announces at every start that
# its optional accelerator is not installed.
QUIET_BELOW_WARNING = ("OpenGL",)


class JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        priority = PRIORITY.get(record.levelno, 6)
        text = super().format(record)
        return "\n".join(f"<{priority}>{line}" for line in text.splitlines())


class RepeatFilter(logging.Filter):
    """Records of the loggers under ``prefixes`` whose message has the same shape (digits aside, first
    60 characters) pass at most once per ``every_s``; the next one that passes says how many were held."""

    def __init__(self, prefixes: tuple[str, ...] = ("can",), every_s: float = 10.0) -> None:
        super().__init__()
        self.prefixes, self.every_s = prefixes, every_s
        self._last: dict[tuple[str, str], float] = {}
        self._held: dict[tuple[str, str], int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.name.startswith(self.prefixes):
            return True
        message = record.getMessage().split("Traceback", 1)[0].strip()  # python-can logs tracebacks as text
        record.msg, record.args = (message.splitlines() or [""])[0][:300], ()
        key = (record.name, re.sub(r"\d+", "#", record.msg[:60]))
        now = time.monotonic()
        if now - self._last.get(key, -1e18) < self.every_s:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._last[key] = now
        held = self._held.pop(key, 0)
        if held:
            record.msg = f"{record.msg} ({held} like it in the last {self.every_s:g} s)"
        return True


class CurrentStderrHandler(logging.StreamHandler):
    """Writes each record to whatever ``sys.stderr`` is at that moment. Under ``myod run``'s live status
    (rich's ``Live``) that is its proxy, which prints the line above the display, where it stays in the
    scrollback; a handler holding the terminal from before had its lines overwritten by the next refresh
    (an operator never saw why the run went to SAFE_HOLD)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # noqa: ANN201 - a text stream
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # noqa: ANN001 - StreamHandler sets it; the current one is used
        pass


def under_journal(environ: dict[str, str] | None = None) -> bool:
    """True when stderr goes to the journal (systemd sets JOURNAL_STREAM to its device:inode)."""
    env = os.environ if environ is None else environ
    stream = env.get("JOURNAL_STREAM", "")
    if not stream:
        return False
    try:
        st = os.fstat(sys.stderr.fileno())
    except (OSError, ValueError):
        return False
    return stream == f"{st.st_dev}:{st.st_ino}"


def setup(level: str = "info") -> None:
    global _listener
    flush()
    handler = CurrentStderrHandler()
    if under_journal():
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    records: queue.SimpleQueue = queue.SimpleQueue()
    to_queue = logging.handlers.QueueHandler(records)
    to_queue.addFilter(RepeatFilter())
    root = logging.getLogger()
    root.handlers[:] = [to_queue]
    root.setLevel(level.upper())
    for name in QUIET_BELOW_WARNING:
        logging.getLogger(name).setLevel(max(logging.WARNING, root.level))
    _listener = logging.handlers.QueueListener(records, handler)
    _listener.start()


def flush() -> None:
    """Write out every queued record and stop the writer thread (at exit, or before a new setup)."""
    global _listener
    if _listener is not None:
        _listener.stop()
        _listener = None
        logging.getLogger().handlers[:] = []


atexit.register(flush)
