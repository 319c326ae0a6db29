"""The TUI on a terminal of the size people have: textual's headless Pilot, no daemon needed (the state
and controller messages are set as the Zenoh callbacks would set them)."""

from __future__ import annotations

import asyncio
import html
import re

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


def screen_text(size: tuple[int, int]) -> str:
    """What is on the screen at ``size``, as text (the screenshot's characters, clipped as shown)."""
    async def run() -> str:
        app = MyodTui(connect="tcp/127.0.0.1:9")  # nothing there: the picture comes from the messages set here
        async with app.run_test(size=size) as pilot:
            app.robot, app.state, app.controller = "arm", STATE, CONTROLLER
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


def test_the_write_key_without_a_config_file_says_how():
    app = MyodTui(connect="tcp/127.0.0.1:9")
    app.action_write_params()
    assert "start the TUI with --config FILE" in app.message
