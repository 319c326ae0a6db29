"""The Zenoh interface against a real daemon in a subprocess on loopback, a plain zenoh-python client
(no myod imports in what it checks), myod.interfaces.client, and the TUI driven headless by textual's Pilot."""

from __future__ import annotations

import asyncio
import json
import subprocess
import time

import pytest

from conftest import MYOD, free_port, get, plain_session, start_daemon, stop, wait_for

pytestmark = pytest.mark.realtime  # every test talks to a daemon running in real time

@pytest.fixture
def daemon(tmp_path):
    port = free_port()
    proc = start_daemon(tmp_path, port)
    session = plain_session(port)
    try:
        assert wait_for(lambda: any(r.ok for r in session.liveliness().get("myod/arm/alive", timeout=0.5))), \
            "daemon did not come up"
        yield port, proc, session
    finally:
        session.close()
        stop(proc)


def test_state_at_the_configured_rate_and_params_echoed(daemon):
    port, proc, session = daemon
    states, views = [], []
    sub = session.declare_subscriber("myod/arm/state", lambda s: states.append(json.loads(s.payload.to_string())))
    view = session.declare_subscriber("myod/arm/view", lambda s: views.append(json.loads(s.payload.to_string())))
    time.sleep(2.0)
    n = len(states)
    # 100 Hz: one state a cycle. On a busy machine the loop misses deadlines (each skips a cycle, counted
    # in the state's overruns); never more states than cycles.
    missed = states[-1]["overruns"] - states[0]["overruns"] if states else 0
    assert n <= 230 and (n >= 150 or missed >= 150 - n), (n, missed)
    # The view (what the TUI reads): the very state messages, every 5th cycle (zenoh.view_hz 20 at 100 Hz).
    view.undeclare()
    assert len(views) >= 10 and all((v["seq"] - 1) % 5 == 0 for v in views)
    by_seq = {m["seq"]: m for m in states}
    assert all(by_seq[v["seq"]] == v for v in views if v["seq"] in by_seq)
    first = states[-1]
    assert first["schema"] == "myod.state/1" and first["state"] == "RUNNING" and len(first["x"]) == 11
    assert first["muscles"][0] == "shoulder_front"
    ok, reply = get(session, "myod/arm/params")
    assert ok and reply["params"]["kappa"]["value"] == 0.4 and reply["params"]["kappa"]["max"] == 10.0
    ok, reply = get(session, "myod/arm/params", json.dumps({"kappa": 0.55, "tau": 30}))
    assert ok and reply["params"]["kappa"]["value"] == 0.55 and reply["params"]["tau"]["value"] == 30
    seq = states[-1]["seq"]
    assert wait_for(lambda: states[-1]["seq"] > seq + 2)
    assert states[-1]["kappa"] == 0.55 and states[-1]["tau"] == 30
    sub.undeclare()


@pytest.mark.parametrize("payload, message", [
    ('{"kappa": NaN}', "kappa: must be finite"),
    ('{"kappa": -1}', "kappa: -1 is outside"),
    ('{"kappa": 50}', "kappa: 50 is outside"),
    ('{"kappa": 0.5, "zeta": 1}', "zeta: unknown parameter"),
    ('{"kappa": "big"}', "kappa: must be a number"),
    ("not json", "payload is not JSON"),
    ("[1, 2]", "expected a JSON object"),
])
def test_invalid_params_are_rejected_and_change_nothing(daemon, payload, message):
    port, proc, session = daemon
    ok, reply = get(session, "myod/arm/params", payload)
    assert not ok and message in reply["error"]
    # A valid change is answered only once the loop has applied it, in a cycle after anything the rejected
    # one could have queued: what the reply then shows is what the loop runs with.
    ok, reply = get(session, "myod/arm/params", json.dumps({"r": 1.0e-3}))
    assert ok and reply["params"]["kappa"]["value"] == 0.4 and reply["params"]["tau"]["value"] == 40


def test_commands_and_events(daemon):
    port, proc, session = daemon
    events = []
    session.declare_subscriber("myod/arm/events", lambda s: events.append(json.loads(s.payload.to_string())))
    ok, reply = get(session, "myod/arm/cmd", '{"action": "resume"}')
    assert not ok and "only from PAUSED" in reply["error"]
    ok, reply = get(session, "myod/arm/cmd", '{"action": "estop"}')
    assert ok and reply["state"] == "ESTOP"
    ok, reply = get(session, "myod/arm/cmd", '{"action": "resume"}')
    assert not ok and "clear_fault first" in reply["error"]
    ok, reply = get(session, "myod/arm/cmd", '{"action": "fly"}')
    assert not ok and "unknown action" in reply["error"]
    assert wait_for(lambda: any(e["kind"] == "state" and "ESTOP" in e["message"] for e in events))


def test_an_estop_raced_by_clear_fault_resume_and_reset_stays_estop(daemon):
    """Two operators at once: one clears and resumes (and resets) while the other hits E-stop, all queries
    in flight together. Whatever cycle each lands in, the E-stop wins: nothing asked before it took effect
    leaves ESTOP. (Asked after it, in the same cycle: tests/test_requests.py, where the cycle is known.)"""
    port, proc, session = daemon
    states = []
    ok, reply = get(session, "myod/arm/cmd", '{"action": "estop"}')
    assert ok and reply["state"] == "ESTOP"
    for _ in range(5):
        pending = [session.get("myod/arm/cmd", payload=json.dumps({"action": a}), timeout=3.0)
                   for a in ("clear_fault", "resume", "reset", "estop")]
        replies = [list(p) for p in pending]
        assert all(len(r) == 1 for r in replies)
        sub = session.declare_subscriber("myod/arm/state", lambda s: states.append(json.loads(s.payload.to_string())))
        time.sleep(0.3)
        sub.undeclare()
        assert states and {m["state"] for m in states} == {"ESTOP"}, {m["state"] for m in states}
        states.clear()
        # In the E-stop's cycle (nearly always) they are refused, saying why; in an earlier one they did
        # what they say, and the E-stop then came after them.
        errors = [json.loads(r[0].err.payload.to_string())["error"] for r in replies if not r[0].ok]
        assert all("E-stop came at the same time" in e or "only from PAUSED" in e for e in errors), errors
        ok, reply = get(session, "myod/arm/cmd", '{"action": "clear_fault"}')  # asked after: it counts
        assert ok and reply["state"] == "PAUSED"
        ok, reply = get(session, "myod/arm/cmd", '{"action": "estop"}')
        assert ok


def test_liveliness_disappears_when_the_daemon_stops(tmp_path):
    port = free_port()
    proc = start_daemon(tmp_path, port)
    session = plain_session(port)
    try:
        alive = lambda: any(r.ok for r in session.liveliness().get("myod/arm/alive", timeout=0.5))  # noqa: E731
        assert wait_for(alive)
        out, err = stop(proc)
        assert proc.returncode == 0, err
        assert wait_for(lambda: not alive(), timeout=5.0)
    finally:
        session.close()


def test_read_only_daemon_refuses_changes_but_takes_estop(tmp_path):
    port = free_port()
    proc = start_daemon(tmp_path, port, read_only=True)
    try:
        from myod.interfaces.client import MyodClient, MyodError

        with MyodClient(f"tcp/127.0.0.1:{port}") as client:
            assert wait_for(lambda: client.robots() == ["arm"])
            assert client.params("arm")["kappa"]["value"] == 0.4
            with pytest.raises(MyodError, match="read-only"):
                client.set_params("arm", kappa=0.5)
            with pytest.raises(MyodError, match="read-only"):
                client.command("arm", "hold")
            assert client.command("arm", "estop")["state"] == "ESTOP"
    finally:
        stop(proc)


def waiter(pilot):
    """``await until(predicate, timeout)``: the TUI keeps running while a test waits for what it shows."""
    async def until(predicate, timeout=20.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            await pilot.pause(0.1)
        return False
    return until


def test_tui_tunes_kappa_shows_errors_estops_and_survives_a_restart(tmp_path):
    from myod.interfaces.tui.app import MyodTui

    port = free_port()
    proc = start_daemon(tmp_path, port)

    async def scenario() -> None:
        nonlocal proc
        app = MyodTui(connect=f"tcp/127.0.0.1:{port}")
        async with app.run_test(size=(140, 45)) as pilot:
            until = waiter(pilot)
            assert await until(lambda: app.state is not None), "no state reached the TUI"
            assert "arm" in app.alive
            await pilot.press("plus")
            assert await until(lambda: abs(app.state["kappa"] - 0.41) < 1e-9)
            await pilot.press("k")
            await pilot.press(*"0.3", "enter")
            assert await until(lambda: abs(app.state["kappa"] - 0.3) < 1e-9)
            await pilot.press("k")
            await pilot.press(*"-5", "enter")
            assert await until(lambda: "refused" in app.message)
            assert "outside" in app.message and abs(app.state["kappa"] - 0.3) < 1e-9
            await pilot.press("e")
            assert await until(lambda: app.state["state"] == "ESTOP")
            screen = app.query_one("#state").render()
            assert "ESTOP" in str(screen)
            stop(proc)
            assert await until(lambda: "arm" not in app.alive, timeout=10)
            proc = start_daemon(tmp_path, port)
            assert await until(lambda: "arm" in app.alive and app.state["state"] == "RUNNING", timeout=30)

    try:
        asyncio.run(scenario())
    finally:
        stop(proc)


def test_tui_jogs_the_selected_muscle_while_paused(tmp_path):
    """h holds, n selects a muscle, j / J shorten / lengthen it by 0.05 a press (the daemon moves it
    through the watchdog), the others stay; jogging while RUNNING is refused with a word why."""
    from rich.console import Console

    from myod.interfaces.tui.app import MyodTui
    from myod.interfaces.tui.render import muscles_table

    port = free_port()
    proc = start_daemon(tmp_path, port)

    async def scenario() -> None:
        app = MyodTui(connect=f"tcp/127.0.0.1:{port}")
        async with app.run_test(size=(140, 45)) as pilot:
            until = waiter(pilot)
            assert await until(lambda: app.state is not None and app.state["state"] == "RUNNING")
            await pilot.press("j")
            assert "only while PAUSED" in app.message
            await pilot.press("h")
            assert await until(lambda: app.state["state"] == "PAUSED")
            biceps = app.state["muscles"].index("biceps")
            await pilot.press(*["n"] * biceps)
            assert app.selected == biceps
            console = Console(width=100, record=True)
            console.print(muscles_table(app.state, app.selected))
            assert "> biceps" in console.export_text()  # the selection is shown
            await pilot.pause(0.5)
            held = list(app.state["setpoint"])
            # Shortening where the watchdog allows it (a slack-ish tendon is never paid out further, a taut one
            # never shortened beyond the over-tension level): the test is about the keys, not those blocks.
            shorten = held[biceps] - 0.2 >= -0.95 and app.state["s"][biceps] < 0.3
            key, step = ("j", -0.05) if shorten else ("J", 0.05)
            await pilot.press(*[key] * 4)
            goal = round(held[biceps] + 4 * step, 4)
            assert await until(lambda: abs(app.state["setpoint"][biceps] - goal) < 0.011), (app.message, goal)
            others = [v for i, v in enumerate(app.state["setpoint"]) if i != biceps]
            assert others == [v for i, v in enumerate(held) if i != biceps]
            assert "ok" in app.message and "jog biceps" in app.message
            await pilot.press("r")
            assert await until(lambda: app.state["state"] == "RUNNING")

    try:
        asyncio.run(scenario())
    finally:
        stop(proc)


def test_params_save_writes_the_live_tuning_into_the_config_file(daemon, tmp_path):
    """Tuning done live (here through the params key, as the TUI does) survives a restart: myod params
    save writes it into the daemon's config file, which then loads with it."""
    import subprocess
    import sys

    from myod.config import load_config

    port, proc, session = daemon
    ok, _ = get(session, "myod/arm/params", json.dumps({"kappa": 0.55, "tau": 30}))
    assert ok
    config = tmp_path / f"daemon-{port}.yaml"
    saved = subprocess.run([sys.executable, "-m", "myod.cli", "params", "save", str(config),
                            "--connect", f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
    assert saved.returncode == 0, saved.stderr
    assert "dep.kappa = 0.55" in saved.stdout and "dep.tau = 30" in saved.stdout
    loaded = load_config(config)
    assert (loaded.dep.kappa, loaded.dep.tau) == (0.55, 30.0)


@pytest.mark.realtime
@pytest.mark.parametrize("command", [["record", "out.mcap", "--duration", "1"], ["params", "save", "x.yaml"]])
def test_a_client_command_with_no_daemon_ends_in_one_line_saying_what_to_check(tmp_path, command):
    """No daemon at the endpoint: one line naming the key asked, myod run, the robot and the endpoint with
    their flags; exit 1 (the robot did not answer), no traceback, no file written."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    done = subprocess.run(MYOD + command[:1] + ["--connect", endpoint] + command[1:], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "is the daemon running (myod run), as robot arm (--robot)" in lines[0]
    assert f"on {endpoint} (--connect)" in lines[0]
    assert not list(tmp_path.iterdir())
