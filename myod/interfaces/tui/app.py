"""The textual app: watch a robot, tune kappa and tau, stop it, jog a muscle while paused.

It reads the state from ``myod/<robot>/view``, published at a rate for eyes (``zenoh.view_hz``, 20 Hz),
so any number of TUIs cost the daemon little. Zenoh callbacks only store the newest messages (and the
last seconds of them, for the traces); a 20 Hz timer redraws from them. Requests to the daemon run in worker threads, so the UI never waits.
"""

from __future__ import annotations

import re
import threading
import time
from collections import deque
from pathlib import Path

from textual.app import App, ComposeResult, ScreenStackError
from textual.binding import Binding
from textual.css.query import NoMatches
from textual.containers import Horizontal
from textual.widgets import Input, RichLog, Static

from myod.control import params
from myod.interfaces.client import DEFAULT_ENDPOINT, MyodClient, MyodError
from myod.interfaces.tui.render import (
    BAR_WIDTH, NARROW_BAR_WIDTH, TALL_ROWS, TRACE_S, WIDE_COLUMNS, heat_map, muscles_table, state_line, traces,
)

JOG_STEP = 0.05  # l units per key press
NO_DAEMON_HINT_S = 3.0  # no daemon alive this long: the state line says what to check
_K, _T = params.BOUNDS["kappa"], params.BOUNDS["tau"]
KEYS = (f"[b]+[/b]/[b]-[/b] kappa ±{_K.step:g}  [b]][/b]/[b]\\[[/b] ±{_K.coarse_step:g}  [b]T[/b]/[b]t[/b] tau "
        f"±{_T.coarse_step:g}  [b]k[/b]/[b]u[/b] type kappa/tau  [b]e[/b] E-STOP  [b]h[/b] hold  [b]r[/b] resume  "
        "[b]c[/b] clear fault  [b]n[/b]/[b]N[/b] muscle  [b]j[/b]/[b]J[/b] jog  [b]w[/b] write params  [b]q[/b] quit")


COMMAND_KEYS = {"clear_fault": "c", "resume": "r", "hold": "h", "estop": "e"}  # as bound below


def with_keys(text: str) -> str:
    """The daemon's words with this TUI's key beside each command they name ("clear_fault (c)")."""
    return re.sub(r"\b(clear_fault|resume|hold|estop)\b(?! \()", lambda m: f"{m[1]} ({COMMAND_KEYS[m[1]]})", text)


def _shape(renderable) -> tuple:  # noqa: ANN001 - a str or Text
    """What decides a text's height in its widget: its lines, and the longest (a line may wrap)."""
    lines = str(renderable).split("\n")
    return len(lines), max(len(line) for line in lines)


class MyodTui(App):
    # Below WIDE_COLUMNS ("narrow"): the muscles with short labels and narrow bars fill the width and the
    # heat map of C is left out; from WIDE_COLUMNS it stands beside them. The keys line wraps, never cut.
    CSS = """
    #robots { height: 1; color: $text-muted; }
    #state { height: auto; }
    #message { height: 1; }
    #main { height: auto; }
    #muscles { width: 1fr; height: auto; }
    #heat { width: 44; height: auto; }
    .narrow #heat { display: none; }
    #traces { height: auto; }
    .short #traces { display: none; }
    #keys { height: auto; color: $text-muted; }
    #events { height: 1fr; min-height: 2; border-top: solid $accent; }
    #entry { display: none; }
    #entry.visible { display: block; }
    """
    BINDINGS = [
        Binding("plus,equals_sign", "nudge('kappa', 1, 0)", "kappa +"),
        Binding("minus", "nudge('kappa', -1, 0)", "kappa -"),
        Binding("right_square_bracket", "nudge('kappa', 1, 1)", "kappa ++", show=False),
        Binding("left_square_bracket", "nudge('kappa', -1, 1)", "kappa --", show=False),
        Binding("T", "nudge('tau', 1, 1)", "tau +"),
        Binding("t", "nudge('tau', -1, 1)", "tau -"),
        Binding("k", "type_value('kappa')", "kappa ="),
        Binding("u", "type_value('tau')", "tau ="),
        Binding("e", "command('estop')", "E-STOP", priority=True),
        Binding("h", "command('hold')", "hold"),
        Binding("r", "command('resume')", "resume"),
        Binding("c", "command('clear_fault')", "clear fault"),
        Binding("n", "select(1)", "muscle"),
        Binding("N", "select(-1)", "muscle back", show=False),
        Binding("j", "jog(-1)", "jog shorter"),
        Binding("J", "jog(1)", "jog longer"),
        Binding("escape", "cancel_entry", show=False),
        Binding("w", "write_params", "write params"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, connect: str = DEFAULT_ENDPOINT, robot: str | None = None,
                 config_path: str | None = None) -> None:
        """``config_path``: the daemon's config file, which the w key writes the live parameters into."""
        super().__init__()
        self.connect = connect
        self.robot = robot
        self.config_path = config_path
        self._config_text = self._read_config()  # what w may overwrite: an edit made meanwhile is refused
        self.client: MyodClient | None = None
        self.alive: set[str] = set()
        self._mounted_at = time.monotonic()
        self.state: dict | None = None
        self.controller: dict | None = None
        self.events: deque[dict] = deque()
        self.history: deque[dict] = deque(maxlen=int(2 * TRACE_S * 100))  # the view messages, for the traces
        self.message = ""
        self._entry_param: str | None = None
        self.selected = 0  # the muscle the jog keys move (index in the state's muscles)
        self._jog_goals: dict[str, float] = {}  # what was asked for while PAUSED, so key presses add up
        self._lock = threading.Lock()
        self._shown: dict[str, tuple] = {}  # per widget, what it shows now (``_show``)
        self._shapes: dict[str, tuple] = {}  # and the shape of that: a change needs a new layout

    def compose(self) -> ComposeResult:
        yield Static(id="robots")
        yield Static(id="state")
        with Horizontal(id="main"):
            yield Static(id="muscles")
            yield Static(id="heat")
        yield Static(id="traces")
        # Disabled (so never focused) until asked for: a focused Input would swallow the key bindings.
        yield Input(id="entry", placeholder="value, Enter to apply, Esc to cancel", disabled=True)
        yield Static(id="message")
        yield Static(KEYS, id="keys")
        yield RichLog(id="events", max_lines=200, markup=True)

    def on_mount(self) -> None:
        self.client = MyodClient(self.connect)
        self._mounted_at = time.monotonic()
        self.client.watch_robots(self._on_alive)
        self.set_focus(None)
        self.set_interval(0.05, self.refresh_view)

    def on_unmount(self) -> None:
        if self.client is not None:
            self.client.close()

    # -- Zenoh threads: store only -------------------------------------------------------------------
    def _on_alive(self, robot: str, alive: bool) -> None:
        with self._lock:
            (self.alive.add if alive else self.alive.discard)(robot)
            if self.robot is None and alive:
                self.robot = robot
                try:
                    self.call_from_thread(self._subscribe)
                except RuntimeError:  # the app quit while this news was on its way: no one to subscribe for
                    pass

    def _subscribe(self) -> None:
        client, robot = self.client, self.robot
        client.subscribe(robot, "view", self._on_view)  # the state at a rate for eyes (zenoh.view_hz)
        client.subscribe(robot, "controller", lambda m: setattr(self, "controller", m))
        client.subscribe(robot, "events", self.events.append)

    def _on_view(self, message: dict) -> None:
        self.state = message
        self.history.append(message)

    # -- the 20 Hz redraw ----------------------------------------------------------------------------
    def refresh_view(self) -> None:
        try:
            self._redraw()
        except (NoMatches, ScreenStackError):  # the screens are being torn down (quitting): nothing to draw on
            pass

    def _show(self, widget: str, shows: tuple, build) -> None:  # noqa: ANN001 - a function making a renderable
        """Static ``widget`` gets ``build()`` only when what it shows (``shows``) changed, and the screen is laid
        out again only when its shape did: rendering a table costs milliseconds, and laying out renders every
        auto-sized widget once more to measure it (most of a TUI's CPU, before)."""
        if self._shown.get(widget) == shows:
            return
        self._shown[widget] = shows
        renderable = build()
        shape = _shape(renderable)
        relayout = self._shapes.get(widget) != shape
        self._shapes[widget] = shape
        self.query_one(f"#{widget}", Static).update(renderable, layout=relayout)

    def _redraw(self) -> None:
        alive = sorted(self.alive)
        robot = self.robot or "-"
        self._show("robots", (alive, robot), lambda: f"robots alive: {', '.join(alive) or 'none'}   showing: {robot}   "
                   f"({self.connect})")
        nobody = not alive and time.monotonic() - self._mounted_at > NO_DAEMON_HINT_S
        state, up = self.state, robot in self.alive
        self._show("state", (state, up, nobody), lambda: state_line(state, up, self.connect if nobody else None))
        if state is not None and state["state"] != "PAUSED":
            self._jog_goals.clear()
        width = self.size.width
        narrow = width < WIDE_COLUMNS
        self.screen.set_class(narrow, "narrow")
        short = self.size.height < TALL_ROWS
        self.screen.set_class(short, "short")
        history, selected = list(self.history), self.selected
        if not short:
            self._show("traces", (len(history), history[-1] if history else None, selected, width),
                       lambda: traces(history, selected, width))
        self._show("muscles", (state, selected, narrow),
                   lambda: muscles_table(state, selected, NARROW_BAR_WIDTH if narrow else BAR_WIDTH, short=True))
        controller = self.controller
        self._show("heat", (controller,), lambda: heat_map(controller))
        self._show("message", (self.message,), lambda: self.message)
        log = self.query_one("#events", RichLog)
        while self.events:
            event = self.events.popleft()
            if event["level"] == "debug":  # e.g. release_blocked: counted, not worth a line here
                continue
            style = {"error": "red", "warning": "yellow"}.get(event["level"], "white")
            log.write(f"[{style}]{event['time']:8.2f}  {event['kind']}: {event['message']}[/{style}]")

    # -- actions -------------------------------------------------------------------------------------
    def _request(self, describe: str, call, note: str | None = None) -> None:
        def work() -> None:
            try:
                call()
                self.message = f"[green]{describe}: ok[/green]" + (f"  [yellow]{note}[/yellow]" if note else "")
            except (MyodError, ValueError) as exc:  # refused by the daemon, or a file not written (unchanged)
                self.message = f"[bold red]{describe} refused: {with_keys(str(exc))}[/bold red]"

        if self.robot is None:
            self.message = "[red]no robot to talk to yet[/red]"
            return
        self.run_worker(work, thread=True, exclusive=False)

    def action_nudge(self, name: str, direction: int, coarse: int) -> None:
        if self.state is None:
            self.message = "[red]no state yet[/red]"
            return
        self._set(name, params.stepped(name, self.state[name], direction, bool(coarse)))

    def _set(self, name: str, value: float) -> None:
        """Checked here against the one table of bounds (``myod.control.params``) the daemon checks against: a
        value beyond them is refused at once, with the daemon's words, and nothing is sent."""
        try:
            params.validate({name: value})
        except params.ParamError as exc:
            self.message = f"[bold red]{name} = {value:g} refused: {exc}[/bold red]"
            return
        self.message = f"{name} -> {value:g} ..."
        self._request(f"{name} = {value:g}", lambda: self.client.set_params(self.robot, **{name: value}),
                      params.outside_recommended(name, value))

    def _read_config(self) -> str | None:
        if self.config_path is None:
            return None
        try:
            return Path(self.config_path).read_text()
        except (OSError, UnicodeDecodeError):
            return None  # w will say why it cannot

    def action_write_params(self) -> None:
        """The live parameters into the config file given with --config (comments kept)."""
        if self.config_path is None:
            self.message = "[red]w: start the TUI with --config FILE to write the parameters back[/red]"
            return

        def write() -> None:
            from myod.interfaces.params_file import ParamsFileError, write_params

            values = {name: p["value"] for name, p in self.client.params(self.robot).items()}
            try:
                self._config_text = write_params(self.config_path, values, read_before=self._config_text)
            except ParamsFileError as exc:
                if "changed on disk" in str(exc):  # the next w writes over the edit, as the user then means
                    self._config_text = self._read_config()
                    raise ParamsFileError(f"{exc}: press w again to write anyway") from None
                raise

        self._request(f"parameters written to {self.config_path}", write)

    def action_command(self, action: str) -> None:
        self._request(action, lambda: self.client.command(self.robot, action))

    def action_select(self, direction: int) -> None:
        if self.state is not None:
            self.selected = (self.selected + direction) % len(self.state["muscles"])

    def action_jog(self, direction: int) -> None:
        """The selected muscle JOG_STEP shorter or longer, while PAUSED (the daemon checks too)."""
        state = self.state
        if state is None or state["state"] != "PAUSED":
            self.message = "[red]jog: only while PAUSED (h to hold first)[/red]"
            return
        name = state["muscles"][self.selected]
        if not state["connected"][self.selected]:
            self.message = f"[red]jog: {name} is not connected[/red]"
            return
        start = self._jog_goals.get(name, state["setpoint"][self.selected])
        goal = self._jog_goals[name] = round(min(1.0, max(-1.0, start + direction * JOG_STEP)), 4)
        self._request(f"jog {name} to {goal:+.2f}", lambda: self.client.jog(self.robot, name, goal))

    def action_type_value(self, name: str) -> None:
        entry = self.query_one("#entry", Input)
        self._entry_param = name
        entry.placeholder = f"new {name}, Enter to apply, Esc to cancel"
        entry.value = ""
        entry.disabled = False
        entry.add_class("visible")
        entry.focus()

    def action_cancel_entry(self) -> None:
        entry = self.query_one("#entry", Input)
        entry.remove_class("visible")
        entry.disabled = True
        self._entry_param = None
        self.set_focus(None)

    def on_input_submitted(self, submitted: Input.Submitted) -> None:
        name = self._entry_param
        self.action_cancel_entry()
        if name is None:
            return
        try:
            value = float(submitted.value)
        except ValueError:
            self.message = f"[bold red]{name}: {submitted.value!r} is not a number[/bold red]"
            return
        self._set(name, value)
