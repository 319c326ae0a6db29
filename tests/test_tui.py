"""The TUI on a terminal of the size people have: textual's headless Pilot, no daemon needed (the state
and controller messages are set as the Zenoh callbacks would set them)."""

from __future__ import annotations

import asyncio
import html
import re

import numpy as np

from myod.interfaces.tui.app import MyodTui
from myod.interfaces.tui.render import short_labels, state_line

MUSCLES = ["shoulder_front", "shoulder_front_lat", "shoulder_lat", "shoulder_back_lat", "shoulder_back",
           "shoulder_back_med", "shoulder_med", "shoulder_front_med", "biceps", "triceps", "biarticular"]
N = len(MUSCLES)
STATE = {"schema": "myod.state/1", "state": "RUNNING", "reason": "started", "time": 12.3, "muscles": MUSCLES,
         "connected": [True] * N, "x": [0.1 * i - 0.5 for i in range(N)], "y": [0.05 * i for i in range(N)],
         "l": [0.0] * N, "s": [0.1] * N, "setpoint": [0.0] * N, "kappa": 0.4, "tau": 40.0, "reflexes": 2,
         "overruns": 0, "flags": {"valid": [True] * N, "reflex": [False] * N, "release_blocked": [False] * N,
                                  "over_tension": [False] * N}}
CONTROLLER = {"muscles": MUSCLES, "C": [[((i * j) % 7 - 3) / 3 for j in range(N)] for i in range(N)],
              "eigenvalues": [[0.3, 0.1], [0.3, -0.1]]}
KEYS = ("kappa ±0.01", "±0.1", "tau ±10", "type kappa/tau", "E-STOP", "hold", "resume", "clear fault", "muscle",
        "jog", "write params", "quit")


def view_messages(x_of_t, seconds: float = 12.0, rate_hz: float = 20.0) -> list[dict]:
    """View messages as the daemon publishes them at zenoh.view_hz, every muscle's x = x_of_t(t)."""
    times = np.arange(0.0, seconds, 1.0 / rate_hz)
    return [dict(STATE, time=float(t), x=[float(x_of_t(t)) + 0.01 * i for i in range(N)],
                 s=[0.2 * float(np.sin(t))] * N) for t in times]


def screen_text(size: tuple[int, int], history: list[dict] | None = None, state: dict | None = None) -> str:
    """What is on the screen at ``size``, as text (the screenshot's characters, clipped as shown)."""
    async def run() -> str:
        app = MyodTui(connect="tcp/127.0.0.1:9")  # nothing there: the picture comes from the messages set here
        async with app.run_test(size=size) as pilot:
            app.robot, app.state, app.controller = "arm", state or STATE, CONTROLLER
            app.history.extend(history or [])
            app.alive.add("arm")
            await pilot.pause(0.3)
            svg = app.export_screenshot()
        return html.unescape("".join(re.findall(r"<text[^>]*>(.*?)</text>", svg))).replace("\xa0", " ")
    return asyncio.run(run())


def test_at_80x24_every_muscle_the_state_kappa_and_every_key_are_visible():
    text = screen_text((80, 24))
    for label in short_labels(MUSCLES):
        assert label in text, label
    assert "RUNNING" in text and "kappa 0.4" in text and "tau 40" in text
    for key in KEYS:
        assert key in text, key
    assert "C (normalised)" not in text  # no room for the heat map: left out, not cut
    assert "last 10 s of" not in text  # nor for the traces


def test_at_120x40_the_traces_show_the_selected_muscle_and_the_known_rhythm():
    rng = np.random.default_rng(0)
    text = screen_text((120, 40), view_messages(lambda t: np.sin(2 * np.pi * 0.8 * t)))
    assert "last 10 s of shoulder_front" in text and "dominant 0.80 Hz" in text
    assert re.search(r"x\s+[▁▂▃▄▅▆▇█]{60,}", text)  # a full-width trace
    assert "+0.20" in text or "+0.19" in text  # the s trace's extent
    noise = screen_text((120, 40), view_messages(lambda t: rng.normal()))  # the control: no rhythm
    assert "no dominant rhythm" in noise and "dominant 0." not in noise


def test_at_120x40_the_heat_map_has_all_11_labelled_columns_and_a_colour_scale():
    text = screen_text((120, 40))
    assert "C (normalised)" in text and "1 2 3 4 5 6 7 8 91011" in text
    for k, label in enumerate(short_labels(MUSCLES)):
        assert f"{k + 1:>2} {label}" in text, label
    assert "scale: blue -1 .. 0 .. red +1" in text
    for key in KEYS:
        assert key in text, key


def test_short_labels_are_unambiguous_or_not_used():
    assert short_labels(MUSCLES) == ["sh.fr", "sh.fr-lat", "sh.lat", "sh.bk-lat", "sh.bk", "sh.bk-med", "sh.med",
                                     "sh.fr-med", "biceps", "triceps", "biart"]
    assert short_labels(["front_left_leg_a", "front_left_leg_b"]) == ["front_left_leg_a", "front_left_leg_b"]


def test_kappa_outside_its_recommended_range_is_marked():
    def kappa_style(kappa: float) -> str:
        line = state_line(dict(STATE, kappa=kappa), alive=True)
        return next((str(span.style) for span in line.spans if line.plain[span.start:span.end].startswith("kappa")),
                    "")  # no span: plain text
    assert kappa_style(7.0) == "bold yellow" and kappa_style(0.4) == ""


def test_kappa_is_shown_against_kappa_c_when_the_daemon_knows_one():
    text = screen_text((80, 24), state=dict(STATE, kappa=0.4, kappa_c=0.066))
    assert "kappa 0.4 (6.1x kappa_c 0.066)" in text and "tau 40" in text and "RUNNING" in text
    assert "kappa_c" not in screen_text((80, 24))  # none known: nothing said
    below = state_line(dict(STATE, kappa=0.05, kappa_c=0.066), alive=True)
    assert "(0.76x kappa_c 0.066)" in below.plain
    assert any(str(span.style) == "cyan" for span in below.spans if "kappa_c" in below.plain[span.start:span.end])


def test_the_write_key_without_a_config_file_says_how():
    app = MyodTui(connect="tcp/127.0.0.1:9")
    app.action_write_params()
    assert "start the TUI with --config FILE" in app.message


def test_with_no_daemon_at_its_endpoint_the_tui_says_what_to_check_instead_of_waiting_for_ever(monkeypatch):
    """Nothing answers at the endpoint: after NO_DAEMON_HINT_S the state line names the endpoint, myod run and
    the flag; before that (a daemon may still be coming) it only waits."""
    import myod.interfaces.tui.app as tui_app

    monkeypatch.setattr(tui_app, "NO_DAEMON_HINT_S", 0.5)

    async def run() -> tuple[str, str]:
        app = MyodTui(connect="tcp/127.0.0.1:9")
        async with app.run_test(size=(120, 40)) as pilot:
            await pilot.pause(0.1)
            early = str(app.query_one("#state").render())
            await pilot.pause(1.0)
            return early, str(app.query_one("#state").render())
    early, late = asyncio.run(run())
    assert "waiting for state" in early
    assert "no daemon answers at tcp/127.0.0.1:9" in late and "myod run" in late and "--connect" in late


def test_a_refusal_says_the_next_step_first_and_in_the_tuis_own_keys():
    """r in SAFE_HOLD: the daemon's answer starts with the next step (a long reason is cut at 80 columns),
    and the TUI names its key beside each command the answer names."""
    from myod.events import EventLog
    from myod.interfaces.tui.app import with_keys
    from myod.safety.supervisor import CommandRejected, Supervisor

    supervisor = Supervisor(EventLog())
    supervisor.start(0.0)
    supervisor.trip("20 loop overruns within 1 s: this machine cannot keep the rate", 1.0)
    try:
        supervisor.command("resume", 2.0)
    except CommandRejected as exc:
        refused = f"resume refused: {with_keys(str(exc))}"
    assert refused.startswith("resume refused: resume (r): clear_fault (c) first (state SAFE_HOLD: 20 loop")
    assert with_keys("clear_fault (c) first") == "clear_fault (c) first"  # never twice


def test_a_small_tension_still_shows_on_its_side_of_the_bar_and_zero_shows_none():
    """|s| below 0.1 used to draw the same bar as 0: a tendon a little below pretension looked exactly at it."""
    from myod.interfaces.tui.render import bar

    centre = (12 - 1) // 2
    zero, above, below = (bar(v, -1.0, 1.0, 12).plain for v in (0.0, 0.05, -0.05))
    assert zero.count("█") == 0 and zero[centre] == "│"
    assert above != zero and above[centre + 1] == "█" and "█" not in above[:centre]
    assert below != zero and below[centre - 1] == "█" and "█" not in below[centre + 1:]


def test_a_sparkline_bins_like_array_split_and_leaves_cells_without_samples_blank():
    """The known answer: each cell the mean of its ``np.array_split`` chunk (NaN left out), as a level."""
    from myod.interfaces.tui.render import _LEVELS, sparkline

    def by_chunks(values, low, high, width):  # the plain definition, one chunk at a time
        cells = []
        for chunk in np.array_split(values, width):
            chunk = chunk[np.isfinite(chunk)]
            level = (np.clip(chunk.mean(), low, high) - low) / (high - low) if len(chunk) else None
            cells.append(" " if level is None else _LEVELS[int(round(level * (len(_LEVELS) - 1)))])
        return "".join(cells)

    rng = np.random.default_rng(3)
    for n, width in ((200, 93), (7, 20), (50, 50), (1, 8), (301, 8)):
        values = 2 * rng.normal(size=n)
        values[rng.random(n) < 0.3] = np.nan
        assert sparkline(values, -2.0, 2.0, width).plain == by_chunks(values, -2.0, 2.0, width), (n, width)
    ramp = sparkline(np.concatenate([np.full(8, np.nan), np.linspace(-1, 1, 8)]), -1.0, 1.0, 16).plain
    assert ramp == " " * 8 + "▁▂▃▄▅▆▇█"  # a trace not full yet: blank, then the known ramp


def test_the_screen_follows_each_new_message_and_nothing_else_redraws_it():
    """Widgets are redrawn only when what they show changed: a new state, a new C, a new history entry
    still reach the screen; an unchanged frame renders nothing again."""
    async def run() -> list[str]:
        app = MyodTui(connect="tcp/127.0.0.1:9")
        seen = []
        async with app.run_test(size=(120, 40)) as pilot:
            app.robot, app.state, app.controller = "arm", STATE, CONTROLLER
            app.alive.add("arm")
            await pilot.pause(0.3)
            heat = app.query_one("#heat")
            calls = []
            real_update = heat.update
            heat.update = lambda *a, **k: (calls.append(1), real_update(*a, **k))
            await pilot.pause(0.3)  # several frames, nothing new
            seen.append(f"unchanged frames updated the heat map {len(calls)} times")
            app.state = dict(STATE, kappa=0.55, reflexes=7)
            app.controller = dict(CONTROLLER, eigenvalues=[[0.3, 0.25], [0.3, -0.25]])
            await pilot.pause(0.3)
            svg = app.export_screenshot()
            seen.append(html.unescape("".join(re.findall(r"<text[^>]*>(.*?)</text>", svg))).replace("\xa0", " "))
            seen.append(f"{len(calls)}")
        return seen
    unchanged, text, updates = asyncio.run(run())
    assert unchanged == "unchanged frames updated the heat map 0 times"
    assert "kappa 0.55" in text and "reflexes 7" in text and "0.250" in text
    assert updates == "1"


def test_a_redraw_that_fires_while_the_app_is_torn_down_draws_nothing_and_does_not_crash():
    """The 20 Hz timer can fire once more after the screens are gone (seen in CI: ScreenStackError failed a
    test); quitting must not end in a traceback."""
    async def run() -> MyodTui:
        app = MyodTui(connect="tcp/127.0.0.1:9")
        async with app.run_test(size=(120, 40)) as pilot:
            await pilot.pause(0.1)
        return app
    app = asyncio.run(run())
    app.refresh_view()  # no screen on the stack now: the same state the late timer found
    app._on_alive("arm", True)  # and a robot announced by Zenoh's thread just then: no one to subscribe for
