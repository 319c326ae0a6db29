"""Running as a systemd service: the units verify, the notify protocol, journald logging, check-config,
real-time scheduling."""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import REPO, make_config
from myod.registry import create_backend
from myod.control.loop import ControlLoop
from myod.service.realtime import take_realtime
from myod.service.sdnotify import Notifier

MYOD = [sys.executable, "-m", "myod.cli"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (Debian package systemd; .ci/run installs it)")
def test_units_pass_systemd_analyze_verify(tmp_path):
    myod = shutil.which("myod") or str(Path(sys.executable).with_name("myod"))
    assert Path(myod).exists(), "the myod entry point must be installed (pip install -e .)"
    for name in ("myod.service", "myod@.service", "myod-guard.service"):
        text = (REPO / "systemd" / name).read_text().replace("/opt/myod/venv/bin/myod", myod)
        (tmp_path / name.replace("@.", "@arm.")).write_text(text)
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", "myod.service", "myod@arm.service",
                           "myod-guard.service"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


def notify_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(0.1)
    return sock, str(path)


def drain(sock, seconds):
    messages, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            messages.append((time.monotonic(), sock.recv(4096).decode()))
        except socket.timeout:
            pass
    return messages


@pytest.mark.realtime
def test_notify_sequence_of_a_real_daemon(tmp_path, direct_data):
    sock, path = notify_socket(tmp_path)
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(direct_data))
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC="400000")
    proc = subprocess.Popen(MYOD + ["run", "--config", str(config), "--no-zenoh"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        messages = drain(sock, 4.0)
        proc.send_signal(signal.SIGTERM)
        messages += drain(sock, 3.0)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    texts = [m for _, m in messages]
    assert texts[0].startswith("READY=1\nSTATUS=RUNNING")
    pings = [t for t, m in messages if m == "WATCHDOG=1"]
    assert len(pings) >= 8  # every 0.2 s for ~3 s of running
    stopping = [i for i, m in enumerate(texts) if m.startswith("STOPPING=1")]
    assert len(stopping) == 1 and stopping[0] > texts.index("WATCHDOG=1")
    assert any(m.startswith("STATUS=SAFE_HOLD: shutdown") for m in texts[stopping[0]:])


@pytest.mark.realtime
def test_a_stalled_loop_stops_the_watchdog_pings(tmp_path, direct_data):
    sock, path = notify_socket(tmp_path)
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})  # ping every 50 ms
    sent = []
    real_send = notifier.send
    notifier.send = lambda *lines: (sent.append((time.monotonic(), lines)), real_send(*lines))
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))

    def cycle(c):
        notifier.tick()
        if c.index == 50:
            time.sleep(1.0)  # the loop hangs for a second

    loop.run(duration_s=1.0, on_cycle=cycle)
    sock.close()
    times = [t for t, lines in sent if lines == ("WATCHDOG=1",)]
    gaps = np.diff(times)
    assert len(times) >= 15
    assert gaps.max() > 0.95  # nothing while the loop stood still: systemd would kill and restart it
    assert np.sort(gaps)[-2] < 0.1  # otherwise a ping every 50 ms or so


def test_pings_come_only_from_the_loop(tmp_path):
    sock, path = notify_socket(tmp_path)
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})
    sent = []
    for t in [0.0, 0.02, 0.06, 0.1, 0.12, 1.12, 1.14, 1.3]:  # the loop's cycle times, stalled 0.12 -> 1.12
        notifier.tick(now=t)
        sock_messages = drain(sock, 0.01)
        sent += [(t, m) for _, m in sock_messages]
    sock.close()
    assert [t for t, _ in sent] == [0.0, 0.06, 0.12, 1.12, 1.3]  # every 50 ms of loop time, none while stalled


def test_no_notify_socket_no_messages():
    notifier = Notifier({})
    assert not notifier.enabled and notifier.watchdog_interval_s is None
    notifier.ready("x")
    notifier.tick()  # nothing to do, nothing raised


def test_journald_logging_has_priorities_and_no_timestamps(tmp_path):
    log_file = tmp_path / "stderr.txt"
    with log_file.open("w") as stderr:
        st = os.fstat(stderr.fileno())
        env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
        proc = subprocess.run(MYOD + ["run", "--duration", "0.3", "--lockstep", "--no-zenoh", "--backend", "sim"],
                              env=env, stdout=subprocess.PIPE, stderr=stderr, text=True, timeout=60)
    assert proc.returncode == 0
    lines = log_file.read_text().splitlines()
    assert lines and all(line[:3] in ("<6>", "<4>", "<3>", "<7>") for line in lines), lines[:3]
    assert any(line.startswith("<6>myod: running arm") for line in lines)
    assert not any(line[3:7].isdigit() for line in lines)  # no timestamp of our own: journald adds it


def test_log_level_option(tmp_path):
    proc = subprocess.run(MYOD + ["--log-level", "error", "run", "--duration", "0.3", "--lockstep", "--no-zenoh",
                                  "--backend", "sim"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "INFO" not in proc.stderr


def test_check_config(tmp_path, default_data):
    ok = subprocess.run(MYOD + ["check-config", str(REPO / "configs" / "sim-tcp.yaml")], capture_output=True,
                        text=True, timeout=60)
    assert ok.returncode == 0 and "ok (robot arm, backend can, 11 muscles" in ok.stdout
    default_data["rate_hz"] = -5
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(default_data))
    proc = subprocess.run(MYOD + ["check-config", str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "rate_hz: Input should be greater than or equal to 10" in proc.stderr


def test_realtime_priority_taken_or_reported_for_every_thread(caplog):
    """The loop shares the GIL with the telemetry thread and Zenoh's: all of them get the priority (a
    thread started before, here), or the log says why none did."""
    caplog.set_level(logging.INFO)
    started, done = threading.Event(), threading.Event()
    other = threading.Thread(target=lambda: (started.set(), done.wait(60)), daemon=True)
    other.start()
    assert started.wait(10)
    before = {tid: os.sched_getscheduler(tid) for tid in (0, other.native_id)}
    try:
        taken = take_realtime(10)
        if taken:
            assert os.sched_getscheduler(0) == os.sched_getscheduler(other.native_id) == os.SCHED_FIFO
            assert "SCHED_FIFO priority 10 (all" in caplog.text
        else:
            assert "running with normal scheduling" in caplog.text
            assert os.sched_getscheduler(other.native_id) == before[other.native_id]
    finally:
        for tid in os.listdir("/proc/self/task"):  # back to normal for every thread of this test process
            try:
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
            except (ProcessLookupError, PermissionError):
                pass
        done.set()
        other.join(10)
    assert take_realtime(None) is False
