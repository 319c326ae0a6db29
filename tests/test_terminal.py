"""What an operator sees in a terminal: ``myod run`` in a real pseudo-terminal, its output fed to a terminal
emulator (pyte), and the screen read as a person would read it, scrollback included. The bytes a program
wrote are not what stays on a screen: a live display redraws over lines written beside it."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import signal
import struct
import sys
import termios
import time

import pyte
import pytest

from conftest import REPO


class Terminal:
    """A program on a pseudo-terminal of ``cols`` x ``rows``, its screen and scrollback emulated."""

    def __init__(self, args: list[str], cols: int = 100, rows: int = 30) -> None:
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: the program, on the terminal
            os.chdir(REPO)
            os.execvpe(args[0], args, dict(os.environ, TERM="xterm-256color", COLUMNS=str(cols), LINES=str(rows)))
        fcntl.ioctl(self.fd, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        self.screen = pyte.HistoryScreen(cols, rows, history=5000)
        self._stream = pyte.ByteStream(self.screen)
        self.exit_code: int | None = None

    def read(self, seconds: float) -> None:
        """Whatever the program writes for ``seconds`` (or until it ends)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and self.exit_code is None:
            if select.select([self.fd], [], [], 0.05)[0]:
                try:
                    data = os.read(self.fd, 65536)
                except OSError:  # the program ended: the terminal is gone
                    data = b""
                if not data:
                    self._reap()
                    return
                self._stream.feed(data)

    def wait_for(self, text: str, within_s: float) -> bool:
        deadline = time.monotonic() + within_s
        while time.monotonic() < deadline and self.exit_code is None:
            self.read(0.1)
            if text in "\n".join(self.lines()):
                return True
        return text in "\n".join(self.lines())

    def lines(self) -> list[str]:
        """The scrollback, then the screen, as text."""
        history = ["".join(char.data for char in line.values()) for line in self.screen.history.top]
        return [line.rstrip() for line in history + list(self.screen.display)]

    def _reap(self) -> None:
        _, status = os.waitpid(self.pid, 0)
        self.exit_code = os.waitstatus_to_exitcode(status)

    def close(self) -> None:
        if self.exit_code is None:
            os.kill(self.pid, signal.SIGKILL)
            self._reap()
        os.close(self.fd)


@pytest.mark.realtime
def test_a_trip_during_a_live_run_stays_on_the_screen_and_the_live_status_goes_on():
    """SIGSTOP for a second (a stalled machine): the loop trips to FAULT and logs why. With the live status on,
    that line must stay on the screen above it (it used to be overwritten by the next refresh: 0 of the run's
    event lines were visible) and the status must go on updating (it shows the FAULT)."""
    term = Terminal([sys.executable, "-m", "myod.cli", "run", "--config", "configs/sim.yaml", "--no-zenoh",
                     "--duration", "6"])
    try:
        assert term.wait_for("Ctrl-C stops", within_s=60), "\n".join(term.lines())  # the live status is up
        term.read(1.0)
        os.kill(term.pid, signal.SIGSTOP)
        time.sleep(1.0)
        os.kill(term.pid, signal.SIGCONT)
        term.read(60.0)
        lines = term.lines()
    finally:
        term.close()
    text = "\n".join(lines)
    assert term.exit_code == 0, text
    said = [line for line in lines if "-> FAULT: the loop was frozen" in line]  # (from SAFE_HOLD on a busy machine)
    assert said, text
    assert "ERROR myod.events" in said[0]
    assert [line for line in lines if "INFO myod.events: state: INIT -> RUNNING: started" in line], text
    # The live status went on after the trip: its state row shows the FAULT the run ended in.
    assert [line for line in lines if line.lstrip().startswith("state") and "FAULT" in line], text
