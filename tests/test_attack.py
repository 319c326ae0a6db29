"""The running daemon attacked from outside, as a bad day on a robot would: a Zenoh client that tries to
cancel the shutdown or floods the daemon, hostile payloads, a robot link that dies, a robot that is not
there, signals at odd moments, a client that sends megabytes without a frame end. Each of these once
ended with a motor driven after the stop, a traceback, a hang or a flooded journal."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import threading
import time

import can
import pytest
import yaml

from conftest import (MYOD, REPO, Output, free_port, get, not_about_timing, plain_session, start_daemon, stop, summary_of,
                      wait_alive, wait_for, wait_for_port)
from myod.events import EventLog, State
from myod.safety.supervisor import CommandRejected, Supervisor


# -- the shutdown latch ------------------------------------------------------------------------------------------
def test_the_supervisor_leaves_a_shutdown_only_for_estop():
    supervisor = Supervisor(EventLog())
    supervisor.start(0.0)
    supervisor.shutdown(1.0)
    for action in ("clear_fault", "resume", "hold", "reset"):
        with pytest.raises(CommandRejected, match="shutting down"):
            supervisor.command(action, 1.1)
    assert supervisor.state == State.SAFE_HOLD and supervisor.ramping_home and not supervisor.controlling
    supervisor.command("estop", 1.2)
    assert supervisor.state == State.ESTOP
    with pytest.raises(CommandRejected, match="shutting down"):
        supervisor.command("clear_fault", 1.3)
    assert supervisor.ramping_home and not supervisor.controlling


@pytest.mark.realtime
def test_no_zenoh_client_can_cancel_the_shutdown(tmp_path):
    """SIGTERM, then clear_fault + resume from a client during the ramp: once DEP drove 109 of the 121 cycles
    after SIGTERM and the daemon exited RUNNING with set points near +-0.9."""
    port = free_port()
    proc = start_daemon(tmp_path, port, {"safety": {"hold_ramp_s": 3.0}})
    session = plain_session(port)
    try:
        assert wait_alive(session), "daemon did not come up"
        events = []
        session.declare_subscriber("myod/arm/events", lambda s: events.append(json.loads(s.payload.to_string())))
        time.sleep(4.0)  # the controller is moving the arm by now (soft start 3 s)
        proc.send_signal(signal.SIGTERM)
        assert wait_for(lambda: any("shutdown" in e["message"] for e in events), timeout=10)
        replies = {action: get(session, "myod/arm/cmd", json.dumps({"action": action}))
                   for action in ("clear_fault", "resume", "hold", "reset")}
        for action, (ok, reply) in replies.items():
            assert not ok and "shutting down" in reply["error"], (action, reply)
        ok, reply = get(session, "myod/arm/cmd", '{"action": "estop"}')
        assert ok and reply["state"] == "ESTOP"
        for action in ("clear_fault", "resume"):
            ok, reply = get(session, "myod/arm/cmd", json.dumps({"action": action}))
            assert not ok and "shutting down" in reply["error"]
        out, err = proc.communicate(timeout=30)
    finally:
        session.close()
        stop(proc)
    assert proc.returncode == 0, err
    figures = summary_of(out)
    assert figures["state"].startswith("ESTOP")
    assert "RUNNING" not in "".join(e["message"] for e in events if "shutdown" not in e["message"]
                                    and e["kind"] == "state" and "INIT" not in e["message"])
    # The ramp reached the safe posture: only a tendon held taut by the reflex may stay a little short.
    assert float(figures["final_setpoint_max_abs"]) < 0.2, figures["final_setpoints"]


# -- hostile requests --------------------------------------------------------------------------------------------
HOSTILE_PAYLOADS = [
    (b'{"kappa": ' + b"9" * 5000 + b"}", "cannot be read"),
    (b"[" * 30_000 + b"]" * 30_000, "nested too deeply"),
    (b'{"kappa": 0.5, "x": "\xff\xfe"}', "not UTF-8"),
    (b" " * 70_000, "too large"),
    (b'{"action": "' + b"a" * 10_000 + b'"}', None),
]


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    """One daemon for the request attacks (they leave it running, or say why not)."""
    tmp_path = tmp_path_factory.mktemp("attacked")
    port = free_port()
    proc = start_daemon(tmp_path, port)
    session = plain_session(port)
    try:
        assert wait_alive(session), "daemon did not come up"
        yield port, proc, session
    finally:
        session.close()
        stop(proc)


@pytest.mark.parametrize("payload, message", HOSTILE_PAYLOADS, ids=["huge-int", "deep", "not-utf8", "large", "long-action"])
@pytest.mark.parametrize("key", ["params", "cmd"])
def test_every_hostile_payload_gets_an_error_reply(attacked, key, payload, message):
    port, proc, session = attacked
    ok, reply = get(session, f"myod/arm/{key}", payload, timeout=5.0)
    assert not ok
    if message is not None:
        assert message in reply["error"]
    if key == "cmd" and message is None:
        assert "unknown action" in reply["error"] and len(reply["error"]) < 300
    ok, reply = get(session, "myod/arm/params")
    assert ok and reply["params"]["kappa"]["value"] == 0.4  # nothing changed
    assert proc.poll() is None


def test_a_request_flood_is_bounded_and_estop_still_goes_first(attacked):
    """600 parameter sets at once: every one is answered (applied, or refused as busy), the last applied
    value is one that was sent, state keeps flowing, and an estop sent into the flood takes effect."""
    port, proc, session = attacked
    states = []
    sub = session.declare_subscriber("myod/arm/state", lambda s: states.append(json.loads(s.payload.to_string())))
    answers: list[tuple[bool, str]] = []
    lock = threading.Lock()

    def collect(reply):
        with lock:
            answers.append((reply.ok is not None, (reply.ok or reply.err).payload.to_string()))

    values = [round(0.30 + 0.0001 * i, 4) for i in range(600)]
    for value in values:
        session.get("myod/arm/params", collect, payload=json.dumps({"kappa": value}), timeout=10.0)
    ok, reply = get(session, "myod/arm/cmd", '{"action": "estop"}', timeout=5.0)
    assert ok and reply["state"] == "ESTOP"
    assert wait_for(lambda: len(answers) == len(values), timeout=20), len(answers)
    accepted = [json.loads(body)["params"]["kappa"]["value"] for good, body in answers if good]
    refused = [json.loads(body)["error"] for good, body in answers if not good]
    assert accepted and all(v in values for v in accepted)
    assert all("busy" in e for e in refused), refused[:3]
    n = len(states)
    assert wait_for(lambda: len(states) > n + 50, timeout=5)  # still publishing at its rate
    assert states[-1]["state"] == "ESTOP" and states[-1]["kappa"] in values
    sub.undeclare()
    ok, reply = get(session, "myod/arm/cmd", '{"action": "clear_fault"}')
    assert ok
    assert proc.poll() is None


# -- the robot link ----------------------------------------------------------------------------------------------
def tcp_daemon_config(tmp_path, port: int, **options) -> str:
    config = not_about_timing(yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text()))
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    config["backend"]["options"].update(options)
    path = tmp_path / f"tcp-{port}.yaml"
    path.write_text(yaml.safe_dump(config))
    return str(path)


@pytest.mark.realtime
def test_a_link_lost_mid_run_ends_in_fault_with_a_summary(tmp_path):
    """Kill `myod sim` under a running daemon: once a BrokenPipeError traceback, exit 1, no summary."""
    port = free_port()
    sim = subprocess.Popen(MYOD + ["sim", "--listen", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        run = subprocess.Popen(MYOD + ["run", "--no-zenoh", "--config", tcp_daemon_config(tmp_path, port)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        log = Output(run, run.stderr)
        assert log.wait_for("INIT -> RUNNING", timeout=120), log.text  # running on the robot, however slow
        time.sleep(1.0)
        assert run.poll() is None, log.text
        sim.kill()
        log.finish(timeout=30)
        out, err = run.stdout.read().decode(), log.text
    finally:
        sim.kill()
        sim.communicate()
    assert run.returncode == 3, err
    assert "Traceback" not in err
    figures = summary_of(out)
    assert figures["state"].startswith("FAULT (robot link lost")
    assert "robot link lost" in err


@pytest.mark.realtime
def test_no_robot_at_start_up_is_a_quiet_bounded_wait(tmp_path):
    """Nothing listens: once 277,000 "Failed to connect" lines in 10 s and a TimeoutError traceback."""
    port = free_port()
    started = time.monotonic()
    proc = subprocess.run(MYOD + ["run", "--no-zenoh", "--config", tcp_daemon_config(tmp_path, port,
                                                                                   bringup_timeout_s=3.0)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert time.monotonic() - started < 20
    assert "Traceback" not in proc.stderr
    assert f"cannot reach the robot: no CAN server (socketcand) at 127.0.0.1:{port} within 3 s" in proc.stderr
    assert len(proc.stderr.splitlines()) < 15, proc.stderr[:2000]


@pytest.mark.realtime
def test_a_signal_ends_the_wait_for_a_robot(tmp_path):
    port = free_port()
    proc = subprocess.Popen(MYOD + ["run", "--no-zenoh", "--config", tcp_daemon_config(tmp_path, port,
                                                                                     bringup_timeout_s=60.0)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "stopped by SIGTERM" in err and "Traceback" not in err


@pytest.mark.realtime
def test_zenoh_problems_are_config_errors_before_the_robot_is_armed(tmp_path):
    """A port another process holds, an address that is not this machine's: exit 2 naming zenoh.listen."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = holder.getsockname()[1]
        for listen, hint in ((f"tcp/127.0.0.1:{taken}", "another program listens there: give this daemon another "
                              "endpoint with --zenoh-listen"), ("tcp/10.255.255.1:7447", "")):
            data = yaml.safe_load((REPO / "configs" / "sim.yaml").read_text())
            data["zenoh"] = {"listen": [listen]}
            path = tmp_path / "zenoh.yaml"
            path.write_text(yaml.safe_dump(data))
            proc = subprocess.run(MYOD + ["run", "--config", str(path), "--duration", "1"], capture_output=True,
                                  text=True, timeout=60)
            assert proc.returncode == 2, proc.stderr
            assert "zenoh.listen: cannot open the Zenoh session" in proc.stderr and hint in proc.stderr
            assert "running arm" not in proc.stderr and ".rs:" not in proc.stderr


@pytest.mark.realtime
def test_a_second_daemon_on_the_same_port_names_the_first_and_runs_with_zenoh_listen(tmp_path):
    port = free_port()
    first = start_daemon(tmp_path, port)
    try:
        session = plain_session(port)
        try:
            assert wait_alive(session), "the first daemon did not come up"
        finally:
            session.close()
        config = tmp_path / f"daemon-{port}.yaml"
        second = subprocess.run(MYOD + ["run", "--config", str(config), "--duration", "1"], capture_output=True,
                                text=True, timeout=60)
        assert second.returncode == 2
        assert f"tcp/127.0.0.1:{port}" in second.stderr and "another myod (robot 'arm') listens there" in second.stderr
        assert "--zenoh-listen" in second.stderr and ".rs:" not in second.stderr
        other = f"tcp/127.0.0.1:{free_port()}"
        moved = subprocess.run(MYOD + ["--log-level", "error", "run", "--config", str(config), "--duration", "1",
                                       "--lockstep", "--zenoh-listen", other], capture_output=True, text=True, timeout=120)
        assert moved.returncode == 0, moved.stderr
    finally:
        stop(first)


# -- signals -----------------------------------------------------------------------------------------------------
@pytest.mark.realtime
def test_sighup_stops_with_the_ramp_and_sigusr1_logs_the_status(tmp_path):
    config = tmp_path / "sim.yaml"  # about signals, not the loop's timing: lenient timing trips
    config.write_text(yaml.safe_dump(not_about_timing(yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()))))
    proc = subprocess.Popen(MYOD + ["run", "--no-zenoh", "--config", str(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    log = Output(proc, proc.stderr)
    try:
        assert log.wait_for("INIT -> RUNNING", timeout=120), log.text
        proc.send_signal(signal.SIGUSR1)
        time.sleep(1.5)
        assert proc.poll() is None, f"SIGUSR1 killed the daemon: {log.text}"
        proc.send_signal(signal.SIGHUP)
        err = log.finish(timeout=30)
        out = proc.stdout.read()
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    figures = summary_of(out)
    assert figures["state"] == "SAFE_HOLD (shutdown)"
    assert "stopping (SIGHUP): ramping to the safe posture" in err
    assert "np." not in out  # plain numbers, not numpy reprs
    assert "'ARMED'" not in figures["backend"]  # disarmed at close, as the boards acknowledged


def handlers_installed(pid: int) -> bool:
    """myod catches SIGHUP once its handlers are in place (CPython alone does not): /proc tells."""
    try:
        with open(f"/proc/{pid}/status") as status:
            caught = next(int(line.split()[1], 16) for line in status if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught & (1 << (signal.SIGHUP - 1)))


@pytest.mark.realtime
@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.15, 0.3, 0.6])
def test_a_signal_early_in_start_up_prints_no_traceback(delay_s):
    """From the moment myod's handlers are in place (the first thing main does; before, for a few tens of
    milliseconds, the interpreter is still loading the module), during the heavy imports, the config, the
    bring-up: once a KeyboardInterrupt traceback in the first 0.3 s."""
    proc = subprocess.Popen(MYOD + ["run", "--no-zenoh", "--duration", "5"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert wait_for(lambda: handlers_installed(proc.pid), timeout=30, step=0.002)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
    assert proc.returncode == 0


# -- the simulator's socketcand server ---------------------------------------------------------------------------
@pytest.mark.realtime
def test_myod_sim_survives_megabytes_without_a_frame_end(tmp_path):
    """5 MB with no ">": the old parser rescanned its buffer for every chunk and stalled."""
    port = free_port()
    sim = subprocess.Popen(MYOD + ["sim", "--listen", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        listener = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)
        with socket.create_connection(("127.0.0.1", port)) as attacker:
            assert attacker.recv(64) == b"< hi >"
            attacker.sendall(b"< open can0 >")
            assert attacker.recv(64) == b"< ok >"
            attacker.sendall(b"< rawmode >")
            assert attacker.recv(64) == b"< ok >"
            junk = b"<" + b"9" * (5 << 20)
            attacker.sendall(junk)
            attacker.sendall(b"< send 7E5 1 AA >")
            deadline = time.monotonic() + 10
            seen = False
            while time.monotonic() < deadline and not seen:
                msg = listener.recv(timeout=0.5)
                seen = msg is not None and msg.arbitration_id == 0x7E5
            assert seen, "the frame after the junk never reached the bus"
        listener.shutdown()
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.communicate(timeout=30)
        sim.kill()
