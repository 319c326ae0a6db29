"""``myod run`` as a user runs it: lockstep summary, real-time logging, clean stops on signals."""

from __future__ import annotations

import ast
import signal
import subprocess
import sys
import time

import pytest

import yaml

from conftest import REPO, Output, summary_of, tripped_by_load

MYOD = [sys.executable, "-m", "myod.cli"]


def test_lockstep_run_prints_a_summary():
    proc = subprocess.run(MYOD + ["run", "--duration", "20", "--lockstep", "--seed", "3", "--no-zenoh"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    figures = summary_of(proc.stdout)
    # 20 s of control, then the shutdown ramp to the safe posture (hold_ramp_s + 0.2 s)
    assert figures["steps"] == "2120" and float(figures["control_time_s"]) == 21.2
    assert figures["state"] == "SAFE_HOLD (shutdown)" and figures["dislocations"] == "0"
    assert float(figures["real_time_factor"]) > 0  # reported (how fast is a matter for tools/bench.py)
    assert float(figures["tip_motion_std_m"]) > 0.02  # the arm moved
    assert 0.0 <= float(figures["slack_fraction"]) <= 1.0


def test_lockstep_needs_a_duration():
    proc = subprocess.run(MYOD + ["run", "--lockstep"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--lockstep: needs --duration" in proc.stderr


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_real_time_run_logs_each_second_and_stops_cleanly_on_signal(sig):
    proc = subprocess.Popen(MYOD + ["run"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    log = Output(proc, proc.stderr)
    try:
        assert log.wait_for("rate=", timeout=120), log.text  # running, its first status line out
        time.sleep(1.0)
        assert proc.poll() is None, log.text  # runs until stopped
        proc.send_signal(sig)
        log.finish(timeout=30)
        out, err = proc.stdout.read().decode(), log.text
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert err.count("rate=") >= 1 and "kappa=0.4" in err  # one status line per second, not a live table
    assert f"stopped by {sig.name}" in err and "Traceback" not in err
    assert "ramping to the safe posture" in err
    figures = summary_of(out)
    # On a busy machine the real-time loop may rightly trip on its timing first; then it says so.
    assert int(figures["steps"]) > 50
    assert figures["state"] == "SAFE_HOLD (shutdown)" or tripped_by_load(figures["state"]), figures["state"]
    assert figures["dislocations"] == "0"
    timing = ast.literal_eval(figures["cycle_timing_ms"])  # the loop's own timing, ms [p50, p99, max]
    assert set(timing) == {"late", "compute", "observers"} and all(0 <= t[0] <= t[1] <= t[2] for t in timing.values())
    assert figures["telemetry_dropped"].isdigit()  # Zenoh ran on the telemetry thread; it says what it missed


def test_backend_override_runs_the_direct_simulator_and_rejects_unknown_names():
    proc = subprocess.run(MYOD + ["run", "--backend", "sim", "--duration", "2", "--lockstep", "--no-zenoh"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "backend" not in summary_of(proc.stdout)  # no CAN driver health: the arm was called directly
    proc = subprocess.run(MYOD + ["run", "--backend", "nope", "--duration", "1", "--lockstep"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "backend.name: unknown backend 'nope'" in proc.stderr


def test_safety_off_is_warned_about_at_every_start(tmp_path):
    config = yaml.safe_load((REPO / "configs" / "sim.yaml").read_text())
    config["safety"] = {"enabled": False}
    path = tmp_path / "unsafe.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = subprocess.run(MYOD + ["run", "--config", str(path), "--duration", "0.5", "--lockstep", "--no-zenoh"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "WARNING myod: safety.enabled: false" in proc.stderr


def test_repeated_library_warnings_are_rate_limited():
    import logging

    from myod.service.logs import RepeatFilter

    kept = RepeatFilter(every_s=10.0)
    records = [logging.LogRecord("can.interfaces.socketcand.socketcand", logging.WARNING, __file__, 1,
                                 "Got incomplete message => waiting for more data %d", (i,), None) for i in range(500)]
    passed = [r for r in records if kept.filter(r)]
    assert len(passed) == 1
    own = logging.LogRecord("myod.events", logging.WARNING, __file__, 1, "reflex", (), None)
    assert all(kept.filter(own) for _ in range(5))  # myod's own lines are never held back
    traced = logging.LogRecord("can.x", logging.ERROR, __file__, 1, "Failed: reset  Traceback (most recent ...", (), None)
    assert kept.filter(traced) and traced.getMessage() == "Failed: reset"


def jog(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(MYOD + ["jog", *args, "--lockstep", "--hold", "1"], capture_output=True, text=True,
                          timeout=120)


def jog_lines(stdout: str) -> list[dict]:
    rows = []
    for line in stdout.splitlines():
        if line.startswith("t "):
            words = line.split()
            rows.append({"l": float(words[5]), "set": float(words[7].rstrip(")")), "tension": float(words[11]),
                         "held": "held back" in line})
    return rows


def test_jog_moves_one_tendon_and_comes_home():
    proc = jog("biceps", "--to", "-0.5")
    assert proc.returncode == 0, proc.stderr
    rows = jog_lines(proc.stdout)
    assert min(r["l"] for r in rows) == pytest.approx(-0.5, abs=0.02)  # got there
    assert abs(rows[-1]["set"]) < 0.01  # and the shutdown ramp took it home
    figures = summary_of(proc.stdout)
    assert figures["dislocations"] == "0" and figures["state"] == "SAFE_HOLD (shutdown)"


def test_jog_never_pays_a_tendon_out_below_the_tension_floor():
    """Paying shoulder_front out to l = 1 would slacken it: the watchdog's release block stops it."""
    proc = jog("shoulder_front", "--to", "1.0")
    assert proc.returncode == 0, proc.stderr
    rows = jog_lines(proc.stdout)
    assert max(r["set"] for r in rows) < 0.8
    assert min(r["tension"] for r in rows) >= 40  # the release level is 50 % of pretension
    assert any(r["held"] for r in rows)


def test_jog_refuses_what_it_cannot_do():
    assert "not a connected muscle" in jog("bicep", "--to", "0.1").stderr
    assert "outside the calibrated range" in jog("biceps", "--to", "1.5").stderr


def test_a_can_interface_this_machine_lacks_is_named_with_what_to_do(tmp_path, monkeypatch):
    """Where SocketCAN cannot work the user is told why and what to do, not "[Errno 97] Address family not
    supported": no CAN in the kernel, no such interface, an interface that is down; check-config warns alike."""
    import socket

    from drivers.transport import socketcan_problem

    class Raw:  # a kernel with CAN: the socket opens
        def __init__(self, *args) -> None:
            pass

        def close(self) -> None:
            pass

    have_can = hasattr(socket, "AF_CAN")
    if have_can:
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        except OSError:
            have_can = False
    if not have_can:
        assert "kernel has no SocketCAN" in socketcan_problem("can0")
        assert "modprobe can_raw" in socketcan_problem("can0") and "socketcand" in socketcan_problem("can0")
        proc = subprocess.run(MYOD + ["check-config", str(REPO / "configs" / "robot.yaml")], capture_output=True,
                              text=True, timeout=60)
        assert proc.returncode == 0 and "WARNING: not on this machine: backend.options: can0: this machine's kernel " \
            "has no SocketCAN" in proc.stderr, proc.stderr
    monkeypatch.setattr(socket, "socket", Raw)
    for name in ("AF_CAN", "SOCK_RAW", "CAN_RAW"):
        monkeypatch.setattr(socket, name, getattr(socket, name, 0), raising=False)
    (tmp_path / "can1").mkdir()
    (tmp_path / "can1" / "operstate").write_text("down\n")
    (tmp_path / "can2").mkdir()
    (tmp_path / "can2" / "operstate").write_text("up\n")
    assert "there is no network interface can0 here" in socketcan_problem("can0", net_devices=tmp_path)
    assert socketcan_problem("can1", 500_000, net_devices=tmp_path) == \
        "can1 is down: sudo ip link set can1 up type can bitrate 500000"
    assert socketcan_problem("can2", net_devices=tmp_path) is None


def test_run_set_changes_keys_for_one_run_checked_as_the_config_is(tmp_path):
    """The gentle first run of docs/hardware.md with no hand edit: --set dep.kappa=0.05; the run's recorded
    config carries it; a key that is not there, a value out of bounds or no '=' is refused naming it, exit 2."""
    from myod.interfaces.record import read_attachments

    recording = tmp_path / "gentle.mcap"
    proc = subprocess.run(MYOD + ["run", "--lockstep", "--duration", "0.5", "--no-zenoh", "--set", "dep.kappa=0.05",
                                  "--set", "safety.hold_ramp_s=0.5", "--record", str(recording)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    recorded = yaml.safe_load(read_attachments(str(recording))["config.yaml"])
    assert recorded["dep"]["kappa"] == 0.05 and recorded["safety"]["hold_ramp_s"] == 0.5
    for setting, said in (("dep.kapa=0.05", "dep.kapa: unknown key (did you mean 'kappa'?)"),
                          ("dep.kappa=-1", "dep.kappa: Input should be greater than or equal to 0.001"),
                          ("dep.kappa", "--set 'dep.kappa': expected KEY=VALUE"),
                          ("dep.kappa.x=1", "--set dep.kappa.x: dep.kappa is a value, not a section")):
        proc = subprocess.run(MYOD + ["run", "--lockstep", "--duration", "0.5", "--no-zenoh", "--set", setting],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and said in proc.stderr and "Traceback" not in proc.stderr, (setting, proc.stderr)
