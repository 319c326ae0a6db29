"""The CAN path across processes and files: traffic logs decoded by cantools, myod sim + myod run over
TCP (socketcand), and SocketCAN on vcan where the kernel has it."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
import yaml

from conftest import (REPO, Output, free_port, not_about_timing, summary_of, third_party_warnings, tripped_by_load,
                      wait_for_port)

MYOD = [sys.executable, "-m", "myod.cli"]
DBC = str(REPO / "configs" / "myoarm.dbc")


def test_can_log_is_decoded_by_cantools_with_the_dbc(tmp_path):
    log = tmp_path / "run.log"
    proc = subprocess.run(MYOD + ["run", "--duration", "1", "--lockstep", "--no-zenoh", "--can-log", str(log)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", DBC], stdin=log.open(),
                             capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    out = decoded.stdout
    for name in ("Status_M0(", "Status_M10(", "Setpoints_B2(", "Sync(", "Heartbeat_B1(", "Command_B0("):
        assert name in out, name
    assert out.count("Status_M3(") >= 100  # one per cycle
    assert "Unknown" not in out


def test_a_lockstep_can_log_has_one_channel_and_simulated_time(tmp_path):
    """Sent and received frames under one channel name (a per-channel filter keeps them all), stamped with
    simulated time from the simulation epoch: 5 simulated seconds span 5 s of the log, not the run's
    wall-clock second."""
    from myod.backend import SIM_EPOCH_S

    path = tmp_path / "run.log"
    proc = subprocess.run(MYOD + ["run", "--duration", "5", "--lockstep", "--no-zenoh", "--can-log", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    frames = list(can.LogReader(str(path)))
    assert {f.channel for f in frames} == {"can0"}
    assert {f.is_rx for f in frames} == {True, False}  # both directions
    times = [f.timestamp - SIM_EPOCH_S for f in frames]
    assert 0.0 <= min(times) < 0.1 and 5.0 <= max(times) < 6.5  # the run and its 1.2 s ramp home
    assert all(b >= a for a, b in zip(times, times[1:]))


def test_can_log_in_asc_and_blf(tmp_path):
    for suffix in (".asc", ".blf"):
        path = tmp_path / f"run{suffix}"
        proc = subprocess.run(MYOD + ["run", "--duration", "0.5", "--lockstep", "--no-zenoh", "--can-log", str(path)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        ids = {msg.arbitration_id for msg in can.LogReader(str(path))}
        assert {0x100, 0x200, 0x280} <= ids


@pytest.mark.realtime
def test_daemon_and_simulator_as_two_processes_over_tcp(tmp_path):
    """The two-process path works: the daemon drives the arm of another process over TCP. Behaviour, not
    speed: on a loaded machine a process can stall for more than the boards' 100 ms host timeout, and the
    boards would rightly hold (that reaction is tested in test_killed_daemon_... and test_can.py), so here
    the timeout is 1 s."""
    port = free_port()
    config = yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text())
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    config["backend"]["options"]["host_timeout_ms"] = 1000
    daemon_config = tmp_path / "daemon.yaml"
    daemon_config.write_text(yaml.safe_dump(config))
    sim = subprocess.Popen(MYOD + ["sim", "--listen", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        run = subprocess.run(MYOD + ["run", "--config", str(daemon_config), "--duration", "12", "--no-zenoh"],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        figures = summary_of(run.stdout)
        assert figures["steps"] == "1320"  # 12 s + shutdown ramp
        # On a loaded machine the real-time loop may rightly trip (stalled, overrun); then the reason must
        # be that one. Otherwise DEP moved the arm.
        held = tripped_by_load(figures["state"])
        assert held or float(figures["motion_amplitude_x"]) > 0.1, figures["state"]
        assert "'READY'" in figures["backend"] and "'ARMED'" not in figures["backend"]  # disarmed, and they said so
        # A sample-driven cycle waits 3 ms for this cycle's samples: on a loaded machine some come late
        # (counted, and the previous cycle's sample is used); how many is a matter of speed (tools/bench.py
        # measures the sample age), that the path keeps working is the behaviour.
        counters = yaml.safe_load(figures["backend"].replace("'", '"'))["counters"]
        assert counters.get("stale_cycles", 0) <= 0.2 * int(figures["steps"]), counters
        # (python-can's socketcand client warned on every TCP segment that split a frame: myod's own does not.)
        assert third_party_warnings(run.stderr) == [], third_party_warnings(run.stderr)[:5]
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=30)
    finally:
        sim.kill()
    assert sim.returncode == 0, err
    assert held or float(summary_of(out)["tip_motion_std_m"]) > 0.02  # the arm itself moved


@pytest.mark.realtime
def test_killed_daemon_leaves_the_arm_held_by_its_boards(tmp_path):
    """SIGKILL: no shutdown ramp, no goodbye frame. The boards' host timeout must catch it."""
    port = free_port()
    config = yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text())
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    daemon_config = tmp_path / "daemon.yaml"
    daemon_config.write_text(yaml.safe_dump(config))
    sim = subprocess.Popen(MYOD + ["sim", "--listen", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    daemon = None
    try:
        assert wait_for_port(port)
        daemon = subprocess.Popen(MYOD + ["run", "--config", str(daemon_config), "--no-zenoh"], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        time.sleep(6.0)  # start-up and a few seconds of motion
        assert daemon.poll() is None, daemon.stderr.read()
        daemon.kill()
        daemon.communicate(timeout=30)
        time.sleep(3.0)  # the arm, unattended
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=30)
    finally:
        sim.kill()
        if daemon is not None:
            daemon.kill()
    figures = summary_of(out)
    assert figures["dislocations"] == "0", err
    assert figures["boards"].count("'HOLD'") == 3 and figures["boards"].count("'latched': 1") == 3  # HOST_TIMEOUT


def has_vcan() -> bool:
    return hasattr(socket, "AF_CAN") and Path("/sys/class/net/vcan0").exists()


@pytest.mark.skipif(not has_vcan(), reason="needs SocketCAN with vcan0 (tools/setup-vcan); this kernel has none")
def test_daemon_and_simulator_over_vcan(tmp_path):
    config = yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text())
    config["backend"]["options"].update(interface="socketcan", channel="vcan0", bus_kwargs={})
    daemon_config = tmp_path / "daemon.yaml"
    daemon_config.write_text(yaml.safe_dump(config))
    sim = subprocess.Popen(MYOD + ["sim", "--interface", "socketcan", "--channel", "vcan0"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        run = subprocess.run(MYOD + ["run", "--config", str(daemon_config), "--duration", "5", "--no-zenoh"],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        assert float(summary_of(run.stdout)["motion_amplitude_x"]) > 0.05
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.communicate(timeout=30)


@contextlib.contextmanager
def virtual_robot(tmp_path, sim_config: str, run_config: str, sim_args: tuple = (), edit=lambda config: None,
                  sim_output: list | None = None, sim_process: list | None = None):
    """`myod sim` (SIM_CONFIG, true wiring; a name in configs/ or a path) as a second process on a free port,
    and the path of RUN_CONFIG pointed at it, with ``edit(config)`` applied (the daemon side's mistakes).
    ``sim_process`` gets the simulator's Popen; ``sim_output`` its standard output when it has ended."""
    port = free_port()
    config = yaml.safe_load((REPO / "configs" / run_config).read_text())
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    edit(config)
    path = tmp_path / f"daemon-{port}.yaml"
    path.write_text(yaml.safe_dump(config))
    sim = subprocess.Popen(MYOD + ["sim", "--config", str(REPO / "configs" / sim_config), "--listen",
                                   f"127.0.0.1:{port}", *sim_args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if sim_process is not None:
        sim_process.append(sim)
    try:
        assert wait_for_port(port)
        yield path, port
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=30)
        sim.kill()
        if sim_output is not None:
            sim_output.append(out)


@pytest.mark.parametrize("sim_config, run_config, waiting_for", [
    ("sim.yaml", "sim-tcp.yaml", "waiting for the heartbeat of board(s) [0, 1, 2]"),
    ("motorboard-sim.yaml", "motorboard-tcp.yaml", "waiting for the status of the motor(s) of shoulder_front"),
], ids=["myod-profile", "motor-board"])
@pytest.mark.realtime
def test_boards_powered_10_s_after_the_daemon_started(tmp_path, sim_config, run_config, waiting_for):
    """The daemon waits, saying once a second what it waits for, and then runs: no restart needed."""
    with virtual_robot(tmp_path, sim_config, run_config, ("--power-on-after", "10"), edit=not_about_timing) as (path, _):
        run = subprocess.run(MYOD + ["run", "--config", str(path), "--duration", "3", "--no-zenoh"],
                             capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    waits = [line for line in run.stderr.splitlines() if waiting_for in line]
    # About one a second while it waited (up to 10 s: fewer when a busy machine started it late), never
    # one per attempt.
    assert 3 <= len(waits) <= 13, len(waits)
    assert "INIT -> RUNNING" in run.stderr
    figures = summary_of(run.stdout)
    assert figures["steps"] == "420", figures  # 3 s and the 1.2 s ramp
    # RUNNING until the end, every cycle valid. On a busy machine `myod sim` may fall behind real time: its
    # arm then moves in slow motion, samples come late (counted, never used), and a motor board's
    # host-side latches rightly stop what they see: the trip must then be one of those.
    if figures["state"] != "SAFE_HOLD (shutdown)":
        assert tripped_by_load(figures["state"], boards_in_another_process=True), run.stdout + run.stderr[-4000:]
    else:
        assert int(figures["invalid_cycles"]) <= 0.5 * 420, run.stdout + run.stderr[-4000:]


@pytest.mark.parametrize("sim_config, run_config, silent_row", [
    ("sim.yaml", "sim-tcp.yaml", "board 0"),  # shoulder_lat is on board 0
    ("motorboard-sim.yaml", "motorboard-tcp.yaml", "shoulder_lat"),
], ids=["myod-profile", "motor-board"])
@pytest.mark.realtime
def test_scan_lists_what_answers_flags_the_unplugged_and_strangers(tmp_path, sim_config, run_config, silent_row):
    import threading

    stop = threading.Event()
    with virtual_robot(tmp_path, sim_config, run_config, ("--unplug", "shoulder_lat")) as (path, port):
        stranger = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)

        def chatter() -> None:
            while not stop.is_set():
                stranger.send(can.Message(arbitration_id=0x7E5, data=b"\x01", is_extended_id=False))
                time.sleep(0.1)

        threading.Thread(target=chatter, daemon=True).start()
        try:
            proc = subprocess.run(MYOD + ["scan", "--config", str(path)], capture_output=True, text=True, timeout=60)
        finally:
            stop.set()
            stranger.shutdown()
    assert proc.returncode == 1, proc.stderr  # something expected is missing
    rows = {line.split()[0] + (" " + line.split()[1] if line.split()[0] == "board" else ""): line
            for line in proc.stdout.splitlines()[1:] if line.startswith("  ") and "unknown" not in line}
    assert "NO ANSWER" in rows[silent_row]
    assert "ok" in rows["biceps"].split() and "NO ANSWER" not in rows["biceps"]
    assert "unknown ID 0x7e5" in proc.stdout
    assert "missing:" in proc.stderr and silent_row in proc.stderr
    assert third_party_warnings(proc.stderr) == [], proc.stderr[-2000:]


def wiring_check(tmp_path, sim_config: str, run_config: str, mistakes, *args: str) -> subprocess.CompletedProcess:
    """myod sim with the true wiring; myod check-wiring with a config that has ``mistakes(config)`` made."""
    def edit(config: dict) -> None:  # the wiring is what is checked here, not the loop's timing
        mistakes(not_about_timing(config))

    with virtual_robot(tmp_path, sim_config, run_config, edit=edit) as (path, port):
        return subprocess.run(MYOD + ["check-wiring", "--config", str(path), *args], capture_output=True, text=True,
                              timeout=300)


def swap_ids(config) -> None:
    for muscle in config["muscles"]:
        if muscle["name"] in ("biceps", "triceps"):
            muscle["id"] = {"biceps": 9, "triceps": 8}[muscle["name"]]


@pytest.mark.realtime
def test_check_wiring_passes_a_right_config_and_names_swapped_ids(tmp_path):
    right = wiring_check(tmp_path, "sim.yaml", "sim-tcp.yaml", lambda config: None)
    assert right.returncode == 0 and "wiring ok" in right.stdout, right.stdout + right.stderr[-2000:]
    assert third_party_warnings(right.stderr) == [], right.stderr[-2000:]  # no third-party chatter on a healthy link
    wrong = wiring_check(tmp_path, "sim.yaml", "sim-tcp.yaml", swap_ids)
    assert wrong.returncode == 1, wrong.stderr[-2000:]
    assert "biceps and triceps look swapped" in wrong.stdout
    assert wrong.stdout.count("swapped") == 1 and "wrong way" not in wrong.stdout


@pytest.mark.realtime
def test_check_wiring_names_swapped_ids_and_a_reversed_motor_on_motor_boards(tmp_path):
    def mistakes(config) -> None:
        board = config["backend"]["options"]["motor_board"]
        board["ids"] = {"biceps": {"command": 0x110 + 9, "status": 0x120 + 18},
                        "triceps": {"command": 0x110 + 8, "status": 0x120 + 16}}
        board["direction"] = board["direction"] | {"shoulder_lat": -1}  # (the other motors' signs stay stated)

    proc = wiring_check(tmp_path, "motorboard-sim.yaml", "motorboard-tcp.yaml", mistakes, "--only", "jogs")
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "biceps and triceps look swapped" in proc.stdout
    assert "shoulder_lat: the springs answered the opposite way" in proc.stdout
    assert "flip the sign of motor_board.direction for shoulder_lat" in proc.stdout


@pytest.mark.realtime
@pytest.mark.parametrize("profile", ["myod", "motor-board"])
def test_a_daemon_frozen_by_sigstop_is_in_a_latched_fault_after_sigcont(tmp_path, profile):
    """SIGSTOP for 2 s (a debugger, a stalled VM), then SIGCONT: meanwhile the boards held (myod's
    protocol) or the motors kept their duty (motor boards, no guard here); afterwards the daemon must not
    drive on as if nothing happened: FAULT, latched, every motor held, until an operator clears it."""
    port = free_port()
    sim_config, run_config = (("sim.yaml", "sim-tcp.yaml") if profile == "myod" else
                              ("motorboard-sim.yaml", "motorboard-tcp.yaml"))
    config = yaml.safe_load((REPO / "configs" / run_config).read_text())
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    daemon_config = tmp_path / "daemon.yaml"
    daemon_config.write_text(yaml.safe_dump(config))
    sim = subprocess.Popen(MYOD + ["sim", "--config", str(REPO / "configs" / sim_config), "--listen",
                                   f"127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    daemon = None
    try:
        assert wait_for_port(port)
        daemon = subprocess.Popen(MYOD + ["run", "--config", str(daemon_config), "--no-zenoh"], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        log = Output(daemon, daemon.stderr)
        assert log.wait_for("INIT -> RUNNING", timeout=120), log.text
        time.sleep(2.0)  # driving the arm
        assert daemon.poll() is None, log.text
        daemon.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        daemon.send_signal(signal.SIGCONT)
        time.sleep(2.0)  # it runs again: long enough to drive on, if it did
        daemon.send_signal(signal.SIGTERM)
        err = log.finish(timeout=60)
        out = daemon.stdout.read()
        sim.send_signal(signal.SIGTERM)
        sim_out, _ = sim.communicate(timeout=30)
    finally:
        sim.kill()
        if daemon is not None:
            daemon.kill()
    assert "summary:" in out, err[-3000:]
    state = summary_of(out)["state"]
    assert state.startswith("FAULT (the loop was frozen for"), (state, err[-2000:])
    assert "nothing drives until clear_fault" in state


@pytest.mark.realtime
def test_check_wiring_measures_the_signs_of_boards_in_another_process_and_writes_them(tmp_path):
    """The open-loop probe in real time over TCP: `myod sim` with the biceps' leads swapped and the arm on
    its stand, the daemon side told nothing (the stand confirmed on standard input)."""
    sim = yaml.safe_load((REPO / "configs" / "motorboard-sim.yaml").read_text())
    sim["backend"]["options"]["motors"]["duty_sign"] = {"biceps": -1}
    (tmp_path / "boards.yaml").write_text(yaml.safe_dump(sim))

    def unmeasured(config) -> None:
        for table in ("direction", "encoder_sign", "spring_sign", "spring_offset_ticks"):
            config["backend"]["options"]["motor_board"].pop(table)

    with virtual_robot(tmp_path, str(tmp_path / "boards.yaml"), "motorboard-tcp.yaml", ("--stand", "300"),
                       edit=lambda config: unmeasured(not_about_timing(config))) as (path, port):
        proc = subprocess.run(MYOD + ["check-wiring", "--config", str(path), "--only", "signs", "--muscles",
                                      "biceps,triceps", "--write", str(tmp_path / "wiring.yaml")], input="\n",
                              capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    written = yaml.safe_load((tmp_path / "wiring.yaml").read_text())["muscles"]
    assert written["biceps"] == {"direction": -1, "encoder_sign": -1, "spring_sign": 1, "spring_offset_ticks": 0}
    assert written["triceps"] == {"direction": 1, "encoder_sign": 1, "spring_sign": 1, "spring_offset_ticks": 0}
