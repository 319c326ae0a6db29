#!/usr/bin/env python3
"""Measure what the README promises: DEP step time, lockstep real-time factors, the CAN path.

    python tools/bench.py [--quick]

Targets: DEP step <= 20 us at n = 11; lockstep (``sim``) >= 50x real time; at 200 Hz with every
observer on (Zenoh, Foxglove, MCAP, TUIs), the loop's thread spends <= 50 us p50 / 200 us p99 per cycle
on them and starts cycles <= 0.5 ms late at p99; CAN reaction time (newest
status frame received -> last set-point frame sent, over the virtual bus) p99 <= 1 ms; ``myod render``
of a 10 s recording within 60 s; 200 Hz with 11
muscles at <= 45 % load on classic CAN; under a flood of 1000 accepted operator requests per second for
10 s, at most 1 % of cycles overrun and an estop is carried out within 20 ms. Timings are printed, never
asserted (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time
from pathlib import Path

import numpy as np

from drivers.protocol import Protocol, bus_load
from myod.registry import create_backend
from myod.config import load_config
from myod.control.dep import DEP
from myod.control.loop import ControlLoop

REPO = Path(__file__).resolve().parent.parent

def dep_step_us(n: int, steps: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    xs = np.cumsum(rng.normal(0, 0.01, (steps, n)), axis=0)
    best = []
    for _ in range(repeats):
        dep = DEP(n, n, kappa=1.0, tau=40.0)
        start = time.perf_counter()
        for x in xs:
            dep.step(x)
        best.append((time.perf_counter() - start) / steps * 1e6)
    return min(best)


def with_backend(config, name: str, **changes):
    backend = config.backend.model_copy(update={"name": name})
    return config.model_copy(update={"backend": backend, **changes})


def lockstep_rtf(config, seconds: float, repeats: int) -> float:
    factors = []
    for _ in range(repeats):
        backend = create_backend(config)
        loop = ControlLoop(config, backend)
        start = time.perf_counter()
        loop.run(duration_s=seconds, lockstep=True)
        factors.append(seconds / (time.perf_counter() - start))
        backend.close()
    return statistics.median(factors)


def physics_rtf(config, seconds: float) -> float:
    import mujoco

    backend = create_backend(with_backend(config, "sim"))
    start = time.perf_counter()
    mujoco.mj_step(backend.arm.model, backend.arm.data, int(seconds * 1000))
    return seconds / (time.perf_counter() - start)


def can_path(config, rate_hz: float, seconds: float) -> tuple[float, float, float]:
    """(reaction p50 ms, p99 ms, frames per simulated second) through the driver and emulated boards."""
    config = with_backend(config, "sim-can", rate_hz=rate_hz)
    backend = create_backend(config)
    frames_before = backend.emulator.frames_received
    sent = [0]
    real_send = backend.emulator.bus.send

    def counting_send(msg, timeout=None):
        sent[0] += 1
        real_send(msg, timeout)

    backend.emulator.bus.send = counting_send
    ControlLoop(config, backend).run(duration_s=seconds, lockstep=True)
    reaction = np.array(backend.reaction_times) * 1e3
    frames = (backend.emulator.frames_received - frames_before + sent[0]) / seconds
    backend.close()
    return float(np.percentile(reaction, 50)), float(np.percentile(reaction, 99)), frames


SUBSCRIBER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
lat = []
sub = s.declare_subscriber("myod/arm/state", lambda m: lat.append(time.time() - json.loads(m.payload.to_string())["stamp"]))
print("ready", flush=True)
time.sleep(float(sys.argv[2]))
s.close()
print(json.dumps(lat[len(lat) // 5:]))
"""


def zenoh_path(rate_hz: float, seconds: float) -> tuple[float, float, float, float]:
    """(publish cost us p50, p99; latency ms p50, p99 to a subscriber process) with the sim backend."""
    import json
    import socket
    import subprocess
    import sys

    from myod.interfaces.zenoh_api import ZenohInterface

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    base = load_config()
    zenoh_options = base.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{port}"]})
    config = with_backend(base, "sim", rate_hz=rate_hz, zenoh=zenoh_options)
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    iface = ZenohInterface(config, loop)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, f"tcp/127.0.0.1:{port}", str(seconds + 1.5)],
                           stdout=subprocess.PIPE, text=True)
    sub.stdout.readline()
    time.sleep(1.0)  # let it connect
    costs = []

    def publish(cycle) -> None:
        start = time.perf_counter()
        iface.on_cycle(cycle)
        costs.append(time.perf_counter() - start)

    loop.run(duration_s=seconds, on_cycle=publish)
    latencies = np.array(json.loads(sub.communicate(timeout=60)[0].strip().splitlines()[-1])) * 1e3
    iface.stop()
    backend.close()
    costs = np.array(costs) * 1e6
    return (float(np.percentile(costs, 50)), float(np.percentile(costs, 99)),
            float(np.percentile(latencies, 50)), float(np.percentile(latencies, 99)))


FOXGLOVE_CLIENT = """
import json, sys, time
from websockets.sync.client import connect
with connect(sys.argv[1], subprotocols=["foxglove.sdk.v1"]) as ws:
    channels = []
    while len(channels) < 5:
        channels += json.loads(ws.recv(timeout=10)).get("channels", [])
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c["id"]}
                                                             for i, c in enumerate(channels)]}))
    print("subscribed", flush=True)
    received, end = 0, time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        try:
            received += isinstance(ws.recv(timeout=0.5), bytes)
        except TimeoutError:
            pass
    print(received)
"""


def foxglove_cost(seconds: float) -> tuple[float, float, float]:
    """(the live Foxglove server's cost per cycle in the loop, us p50 and p99; messages per second a
    WebSocket client in another process, subscribed to every topic, received) with the sim backend in
    real time."""
    import subprocess
    import sys

    from myod.interfaces.foxglove_live import FoxgloveLive, start_server
    from myod.interfaces.messages import MessageBuilder

    config = with_backend(load_config(), "sim")
    config = config.model_copy(update={"foxglove": config.foxglove.model_copy(update={"port": 0})})
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    live = FoxgloveLive(config, MessageBuilder(loop), *start_server(config.foxglove, config.robot))
    client = subprocess.Popen([sys.executable, "-c", FOXGLOVE_CLIENT, f"ws://127.0.0.1:{live.port}",
                               str(seconds + 1.0)], stdout=subprocess.PIPE, text=True)
    client.stdout.readline()
    costs = []

    def serve(cycle) -> None:
        start = time.perf_counter()
        live.on_cycle(cycle)
        costs.append(time.perf_counter() - start)

    loop.run(duration_s=seconds, on_cycle=serve)
    received = int(client.communicate(timeout=60)[0].split()[-1])
    live.stop()
    backend.close()
    costs = np.array(costs) * 1e6
    return float(np.percentile(costs, 50)), float(np.percentile(costs, 99)), received / (seconds + 1.0)


FOXGLOVE_CLIENTS = """
import asyncio, json, sys, time
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

async def client(url, seconds, counts, ready, i):
    async with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels = []
        while len(channels) < 5:
            channels += json.loads(await asyncio.wait_for(ws.recv(), 30)).get("channels", [])
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c["id"]}
                                                                       for k, c in enumerate(channels)]}))
        ready.append(i)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                counts[i] += isinstance(await asyncio.wait_for(ws.recv(), 0.5), bytes)
            except asyncio.TimeoutError:
                pass
            except ConnectionClosed:  # the daemon stopped first (or dropped a client that fell behind)
                return

async def main(url, n, seconds):
    counts, ready = [0] * n, []
    tasks = [asyncio.create_task(client(url, seconds, counts, ready, i)) for i in range(n)]
    while len(ready) < n:
        await asyncio.sleep(0.05)
    print("subscribed", flush=True)
    await asyncio.gather(*tasks)
    print(sum(counts))

asyncio.run(main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3])))
"""


def _watchers(port: int, foxglove_port: int, foxglove_clients: int, tuis: int, watch_s: float):
    """The processes that watch a loop for ``watch_s``: a Zenoh state subscriber (latency), a process of
    ``foxglove_clients`` WebSocket clients, ``tuis`` headless TUIs. ([subscriber, foxglove], [tuis])."""
    import subprocess
    import sys
    from pathlib import Path

    procs = [subprocess.Popen([sys.executable, "-c", SUBSCRIBER, f"tcp/127.0.0.1:{port}", str(watch_s)],
                              stdout=subprocess.PIPE, text=True)]
    if foxglove_clients:
        procs.append(subprocess.Popen([sys.executable, "-c", FOXGLOVE_CLIENTS, f"ws://127.0.0.1:{foxglove_port}",
                                       str(foxglove_clients), str(watch_s)], stdout=subprocess.PIPE, text=True))
    repo = str(Path(__file__).resolve().parent.parent)
    return procs, [subprocess.Popen([sys.executable, "-c", HEADLESS_TUI, f"tcp/127.0.0.1:{port}", str(watch_s)],
                                    cwd=repo) for _ in range(tuis)]


def _watched_config(rate_hz: float, port: int, thread: bool, recording_process: bool = True):
    """The default config on ``sim`` at ``rate_hz``, Zenoh on ``port``, Foxglove on a free port."""
    from myod.config import parse_config

    data = load_config().model_dump()
    data["backend"]["name"], data["rate_hz"] = "sim", rate_hz
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    data["foxglove"].update(enabled=True, port=0)
    data["process"].update(telemetry_thread=thread, recording_process="always" if recording_process else "never")
    return parse_config(data)


def _normal_scheduling() -> None:
    """Every thread of this process back to SCHED_OTHER (after ``take_realtime``)."""
    import os

    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except (ProcessLookupError, PermissionError):
            pass


def observer_load(rate_hz: float, seconds: float, *, tuis: int = 0, foxglove_clients: int = 1,
                  thread: bool = True, realtime_priority: int | None = None, recording_process: bool = True) -> dict:
    """The daemon's loop (``sim``, real time, in this process) with every observer ``myod run`` has:
    Zenoh (a subscriber in another process measures the state's latency), Foxglove (``foxglove_clients``
    WebSocket clients in another process, each subscribed to every topic), an MCAP recording, and
    ``tuis`` headless TUI processes. After 3 s of warm-up: the loop's timing (``CycleTiming``: start
    lateness, compute, the observers' share of the loop's thread) over ``seconds``, overruns, telemetry
    dropped, the state's latency. ``thread=False``: the observers on the loop's thread (the control);
    ``realtime_priority``: the loop's thread at SCHED_FIFO, as ``process.realtime_priority`` does (needs
    the permission; normal scheduling again afterwards); ``recording_process=False``: the recording built
    and written in this process (the control)."""
    import json
    import tempfile
    from pathlib import Path
    from types import SimpleNamespace

    from myod.cli.run import observers
    from myod.control.loop import CycleTiming
    from myod.interfaces.foxglove_live import start_server
    from myod.interfaces.zenoh_api import open_session
    from myod.service.realtime import take_realtime

    with socket_port() as port:
        pass
    config = _watched_config(rate_hz, port, thread, recording_process)
    session, foxglove = open_session(config.zenoh), start_server(config.foxglove, config.robot)
    loop = ControlLoop(config, create_backend(config))
    with tempfile.TemporaryDirectory() as tmp:
        observers(loop, config, session, SimpleNamespace(record=str(Path(tmp) / "load.mcap"), lockstep=False),
                  foxglove)
        procs, tui_procs = _watchers(port, foxglove[1].port, foxglove_clients, tuis, seconds + 6.0)
        try:
            loop.run(duration_s=1.0)  # the clients connect (readiness read below, while it runs)
            for proc in procs:
                proc.stdout.readline()
            loop.run(duration_s=3.0)  # past the soft start, TUIs drawing
            realtime = take_realtime(realtime_priority)
            loop.stats.timing = CycleTiming()
            overruns, dropped = loop.stats.overruns, loop.stats.telemetry_dropped
            loop.run(duration_s=seconds)
            timing = loop.stats.timing.summary_ms()
            result = {"timing_ms": timing, "overruns": loop.stats.overruns - overruns,
                      "dropped": loop.stats.telemetry_dropped - dropped, "realtime": realtime}
        finally:
            _normal_scheduling()
            loop.shutdown()
            loop.stop_observers()
            loop.backend.close()
        latencies = np.array(json.loads(procs[0].communicate(timeout=120)[0].strip().splitlines()[-1])) * 1e3
        result["latency_ms"] = [round(float(np.percentile(latencies, q)), 3) for q in (50, 99)]
        if foxglove_clients:
            words = procs[1].communicate(timeout=120)[0].split()  # none: the clients' process failed (its stderr)
            result["foxglove_messages"] = int(words[-1]) if words and words[-1].isdigit() else None
        for proc in tui_procs:
            proc.wait(timeout=120)
    return result


def recording_and_render(seconds: float) -> tuple[float, float, float, float]:
    """(lockstep real-time factor of ``myod run --backend sim --record``, the same with the recording in the
    daemon's process (the control); seconds ``myod render`` takes for a 10 s recording at 640x480, 30 fps;
    the file's MB per simulated minute)."""
    import os
    import re
    import subprocess
    import sys
    import tempfile

    def record(path: str, duration: float, *extra: str) -> float:
        run = subprocess.run([sys.executable, "-m", "myod.cli", "run", "--backend", "sim", "--lockstep",
                              "--duration", str(duration), "--no-zenoh", "--record", path, *extra],
                             capture_output=True, text=True, check=True)
        return float(re.search(r"real_time_factor\s+([0-9.]+)", run.stdout)[1])

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "run.mcap")
        rtf = record(path, seconds)
        mb_per_min = os.path.getsize(path) / 1e6 / seconds * 60
        in_daemon = record(path, seconds, "--set", "process.recording_process=never")
        short = os.path.join(tmp, "short.mcap")
        record(short, 10)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "myod.cli", "render", short, "--out", os.path.join(tmp, "short.mp4"),
                        "--end", "10"], capture_output=True, check=True)
        return rtf, in_daemon, time.perf_counter() - start, mb_per_min


def _daemon_on(port: int, repo: str):
    """``myod run`` (the default config, real time, Zenoh on ``port``) in a process of its own, its log
    read through a pipe as journald would: (process, config data, [log lines so far])."""
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import yaml

    data = yaml.safe_load((Path(repo) / "configs" / "sim.yaml").read_text())
    data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{port}"]}
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        yaml.safe_dump(data, f)
    env = dict(os.environ, PYTHONPATH=repo)
    daemon = subprocess.Popen([sys.executable, "-m", "myod.cli", "run", "--config", f.name], cwd=repo, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log_lines = [0]

    def read_log() -> None:
        for _ in daemon.stderr:
            log_lines[0] += 1

    threading.Thread(target=read_log, daemon=True).start()
    return daemon, data, log_lines


HEADLESS_TUI = """
import asyncio, sys
from myod.interfaces.tui.app import MyodTui
async def main():
    app = MyodTui(connect=sys.argv[1])
    async with app.run_test(size=(120, 40)) as pilot:  # textual's headless driver: the whole app, traces too
        await pilot.pause(float(sys.argv[2]))
asyncio.run(main())
"""


def tui_overruns(tuis: int, seconds: float) -> int:
    """Loop overruns of ``myod run`` (real time) while ``tuis`` TUI processes watch it for ``seconds``."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    repo = str(Path(__file__).resolve().parent.parent)
    with socket_port() as port:
        pass
    daemon, _, _ = _daemon_on(port, repo)
    time.sleep(4.0)  # up and running
    watchers = [subprocess.Popen([sys.executable, "-c", HEADLESS_TUI, f"tcp/127.0.0.1:{port}", str(seconds)], cwd=repo)
                for _ in range(tuis)]
    for watcher in watchers:
        watcher.wait(timeout=seconds + 60)
    daemon.send_signal(signal.SIGINT)
    out, _ = daemon.communicate(timeout=60)
    found = [line.split()[-1] for line in out.splitlines() if line.strip().startswith("overruns")]
    return int(found[-1]) if found else -1


def _client_session(port: int):
    import json

    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("listen/endpoints", "[]")
    zc.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(zc)


def _flood(session, seconds: float, per_s: float, kind: str, estops: int, answers: dict) -> tuple[list[float], float]:
    """Send the requests at ``per_s`` for ``seconds`` with ``estops`` estop / clear_fault / resume
    round trips spread over them: (the estop round trips in s, the time the sending took in s)."""
    import json

    def answered(reply) -> None:
        if reply.ok is not None:
            answers["ok"] += 1
        else:
            text = json.loads(reply.err.payload.to_string()).get("error", "?")[:40]
            answers["err"] += 1
            answers["errors"][text] = answers["errors"].get(text, 0) + 1

    def command(action: str) -> float:
        start = time.perf_counter()
        list(session.get("myod/arm/cmd", payload=json.dumps({"action": action}), timeout=5.0))
        return time.perf_counter() - start

    estop_every = int(seconds * per_s / (estops + 1))
    round_trips = []
    start = time.perf_counter()
    for i in range(int(seconds * per_s)):
        if kind == "params":
            session.get("myod/arm/params", answered, payload=json.dumps({"kappa": 0.40 + 0.01 * (i % 2)}),
                        timeout=10.0)
        else:
            session.get("myod/arm/cmd", answered, payload='{"action": "reset"}', timeout=10.0)
        if i and i % estop_every == 0 and len(round_trips) < estops:
            round_trips.append(command("estop"))
            command("clear_fault")
            command("resume")
        time.sleep(max(0.0, start + (i + 1) / per_s - time.perf_counter()))
    return round_trips, time.perf_counter() - start


def request_flood(seconds: float, per_s: float, kind: str = "params", estops: int = 5, repo: str | None = None) -> dict:
    """A real ``myod run`` in its own process, and from this one a Zenoh client that sends ``per_s``
    valid parameter sets (``kind`` "params") or ``reset`` commands a second for ``seconds``, with
    ``estops`` estops (each followed by clear_fault and resume) spread over the flood. Returns the overrun
    fraction during the flood (from the daemon's state messages), the estop round trips (the loop calls
    the boards' estop before it answers, so the round trip bounds when the boards got it) and what was
    answered."""
    import json
    from pathlib import Path

    repo = repo or str(Path(__file__).resolve().parent.parent)
    with socket_port() as port:
        pass
    daemon, data, log_lines = _daemon_on(port, repo)
    session = _client_session(port)
    states: list[dict] = []
    answers = {"ok": 0, "err": 0, "errors": {}}
    try:
        deadline = time.monotonic() + 60
        while not any(r.ok for r in session.liveliness().get("myod/arm/alive", timeout=0.5)):
            if time.monotonic() > deadline:
                raise RuntimeError("the daemon did not come up")
        session.declare_subscriber("myod/arm/state", lambda s: states.append(json.loads(s.payload.to_string())))
        time.sleep(4.0)  # past the soft start
        first = states[-1]
        round_trips, sent_s = _flood(session, seconds, per_s, kind, estops, answers)
        last = states[-1]
        lines_during = log_lines[0]
        time.sleep(2.0)  # the last answers
    finally:
        session.close()
        daemon.terminate()
        daemon.communicate(timeout=60)
    cycles = (last["time"] - first["time"]) * data["rate_hz"]
    return {"overrun_fraction": (last["overruns"] - first["overruns"]) / max(cycles, 1.0),
            "estop_ms": [round(t * 1e3, 2) for t in round_trips], "sent_per_s": seconds * per_s / sent_s,
            "answered": answers, "state_messages_per_s": None if cycles <= 0 else
            sum(first["time"] <= s["time"] <= last["time"] for s in states) / (last["time"] - first["time"]),
            "final_state": last["state"], "log_lines": lines_during}


def two_process_sample_age(sim_config: str, run_config: str, seconds: float) -> list[float] | None:
    """Real time through the two-process path (``myod sim`` over TCP): the age of the newest sensor sample
    when the command goes out, p50 and p99 in ms, as the driver reports it."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from myod.config import parse_config
    from myod.yaml_safe import load_yaml

    repo = Path(__file__).resolve().parent.parent
    with socket_port() as port:
        pass
    sim = subprocess.Popen([sys.executable, "-m", "myod.cli", "sim", "--config", str(repo / sim_config),
                            "--listen", f"127.0.0.1:{port}"], cwd=repo, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, env=dict(os.environ, PYTHONPATH=str(repo)))
    try:
        data = load_yaml((repo / run_config).read_text())
        data["backend"]["options"]["bus_kwargs"]["port"] = port
        data["backend"]["options"]["bringup_timeout_s"] = 30.0
        config = parse_config(data)
        backend = create_backend(config)
        loop = ControlLoop(config, backend)
        loop.run(duration_s=seconds)
        loop.shutdown()
        backend.close()
        health = backend.health()
    finally:
        sim.terminate()
        sim.communicate(timeout=30)
    return health.get("command_age_ms_p50_p99") or health.get("reaction_ms_p50_p99")


KHZ_SPLIT = [["shoulder_front", "shoulder_front_lat", "shoulder_lat"],  # + triceps, biarticular on can0
             ["shoulder_back_lat", "shoulder_back", "shoulder_back_med"], ["shoulder_med", "shoulder_front_med", "biceps"]]


def _khz_sim(status_period_s: float):
    """The motor-board virtual arm with its boards reporting every ``status_period_s``, on four buses."""
    from myod.config import set_dotted
    from myod.yaml_safe import load_yaml

    data = load_yaml((REPO / "configs" / "motorboard-sim.yaml").read_text())
    set_dotted(data, "backend.options.motors.status_period_s", status_period_s)
    set_dotted(data, "backend.options.extra_buses", KHZ_SPLIT)
    return data


def host_cost_per_frame(status_period_s: float, seconds: float) -> dict:
    """Lockstep, in one process (virtual buses): the host side's time per cycle (the driver's read, with its
    drain of every frame waiting, and write), per received frame, with the boards on the 4-bus split."""
    from myod.config import parse_config

    config = parse_config(_khz_sim(status_period_s))
    backend = create_backend(config)
    loop = ControlLoop(config, backend)
    loop.run(duration_s=1.0, lockstep=True)
    spent, read, write = [0.0], backend.read, backend.write

    def timed(call):  # noqa: ANN001, ANN202
        def wrapper(*args):  # noqa: ANN002, ANN202
            began = time.perf_counter()
            try:
                return call(*args)
            finally:
                spent[0] += time.perf_counter() - began
        return wrapper
    backend.read, backend.write = timed(read), timed(write)
    received = sum(t.received_frames for t in backend.transports)
    steps = loop.stats.steps
    loop.run(duration_s=seconds, lockstep=True)
    frames = sum(t.received_frames for t in backend.transports) - received
    cycles = loop.stats.steps - steps
    backend.close()
    return {"host_ms_per_cycle": 1e3 * spent[0] / cycles, "frames_per_cycle": frames / cycles,
            "us_per_frame": 1e6 * spent[0] / max(1, frames)}


def kilohertz_split(seconds: float) -> dict:
    """Real time, two processes: ``myod sim`` with 11 boards reporting at 1 kHz on four buses over TCP, the
    daemon planning them (status_hz 1000, max_bus_load 0.9: three motors a bus); the sample age, the daemon's
    CPU per cycle, both processes' share of a core, the overruns."""
    import os
    import subprocess
    import sys

    from myod.config import parse_config
    from myod.yaml_safe import load_yaml

    with socket_port() as port:
        pass
    (path := REPO / ".bench-khz-sim.yaml").write_text(json.dumps(_khz_sim(0.001)))
    sim = subprocess.Popen([sys.executable, "-m", "myod.cli", "sim", "--config", str(path), "--listen",
                            f"127.0.0.1:{port}"], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        data = load_yaml((REPO / "configs" / "motorboard-tcp.yaml").read_text())
        options = data["backend"]["options"]
        options["bus_kwargs"]["port"] = port
        options["extra_buses"] = [{"channel": f"can{i + 1}", "muscles": group, "bus_kwargs": {
            "host": "127.0.0.1", "port": port + 1 + i, "tcp_tune": True}} for i, group in enumerate(KHZ_SPLIT)]
        options["motor_board"].update(status_hz=1000.0, max_bus_load=0.9)
        config = parse_config(data)
        backend = create_backend(config)
        loop = ControlLoop(config, backend)
        loop.run(duration_s=2.0)
        backend.sample_ages.clear()
        backend.command_ages.clear()
        sim_cpu, cpu, wall, steps = _cpu_of(sim.pid), time.process_time(), time.monotonic(), loop.stats.steps
        overruns = loop.stats.overruns
        loop.run(duration_s=seconds)
        wall, cpu = time.monotonic() - wall, time.process_time() - cpu
        health = backend.health()
        result = {"sample_age_ms_p50_p99": health["sample_age_ms_p50_p99"],
                  "command_age_ms_p50_p99": health["command_age_ms_p50_p99"],
                  "daemon_ms_per_cycle": 1e3 * cpu / (loop.stats.steps - steps), "daemon_share": cpu / wall,
                  "sim_share": (_cpu_of(sim.pid) - sim_cpu) / wall, "overruns": loop.stats.overruns - overruns,
                  "state": loop.supervisor.state.value + (f" ({loop.supervisor.reason})" if
                                                          loop.supervisor.state.value != "RUNNING" else "")}
        loop.shutdown()
        backend.close()
    finally:
        sim.terminate()
        sim.communicate(timeout=30)
        path.unlink(missing_ok=True)
    return result


def _cpu_of(pid: int) -> float:
    """A process's CPU seconds so far (Linux /proc)."""
    import os

    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _report_kilohertz(quick: bool) -> None:
    print("Motor boards reporting at 1 kHz (the API does not say how often; the only other public host stopped at two "
          "motors 'due to CAN bandwidth'), 11 motors on four buses (3/3/3/2), 100 Hz")
    for period in (0.01, 0.001):
        cost = host_cost_per_frame(period, 2.0 if quick else 10.0)
        print(f"  lockstep, status every {1e3 * period:4.0f} ms: host {cost['host_ms_per_cycle']:5.2f} ms per cycle, "
              f"{cost['frames_per_cycle']:5.0f} frames per cycle, {cost['us_per_frame']:4.1f} us per frame")
    split = kilohertz_split(5.0 if quick else 20.0)
    print(f"  real time, two processes over TCP: sample age at the read p50/p99 {split['sample_age_ms_p50_p99']} ms   "
          f"target p99 <= 1.5 ms; at the command {split['command_age_ms_p50_p99']} ms;  daemon {split['daemon_ms_per_cycle']:.2f} ms CPU per cycle ({100 * split['daemon_share']:.0f} % "
          f"of a core), myod sim {100 * split['sim_share']:.0f} %;  {split['overruns']} overruns, {split['state']}")


def guard_take_over_ms() -> float:
    """``myod sim`` (motor boards), ``myod guard`` and ``myod run``; the daemon killed with SIGKILL: the
    longest time any emulated motor went without a command frame (the guard's duty 0 ends it)."""
    import sys
    import tempfile
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_motorboard import kill_the_daemon

    return float(kill_the_daemon(Path(tempfile.mkdtemp()), with_guard=True, after_s=3.0)["max_command_gap_ms"])


class socket_port:
    """A free TCP port on 127.0.0.1 (``with socket_port() as port``)."""

    def __enter__(self) -> int:
        import socket

        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            return sock.getsockname()[1]

    def __exit__(self, *exc: object) -> None:
        return None


def _report_transports(config, quick: bool) -> None:
    """The CAN path (reaction time, bus load) and the Zenoh path (publish cost, latency)."""
    protocol = Protocol()
    ids = [m.id for m in config.muscles]
    print(f"CAN, {len(ids)} muscles, virtual bus: reaction = newest status in -> last set point out"
          "   target p99 <= 1 ms")
    for rate in (100, 200, 500):
        p50, p99, frames = can_path(config, rate, 2.0 if quick else 10.0)
        load = bus_load(protocol, ids, rate)
        print(f"  {rate:3d} Hz: reaction p50 {p50:5.2f} ms  p99 {p99:5.2f} ms   {frames:6.0f} frames/s measured,"
              f" {load['frames_per_s']:6.0f} computed, worst-case load {100 * load['load']:5.1f} % of 1 Mbit/s"
              + ("   target <= 45 %" if rate == 200 else ""))
    c50, c99, per_s = foxglove_cost(2.0 if quick else 8.0)
    print(f"Foxglove live server, sim backend in real time, one client subscribed to every topic: cost in the loop "
          f"p50 {c50:5.0f} us  p99 {c99:5.0f} us   {per_s:.0f} messages/s received")
    print("Zenoh, sim backend in real time, state to a subscriber in another process (loopback)")
    for rate in (100, 200):
        c50, c99, l50, l99 = zenoh_path(rate, 2.0 if quick else 8.0)
        print(f"  {rate:3d} Hz: publish cost in the loop p50 {c50:5.0f} us  p99 {c99:5.0f} us   "
              f"latency p50 {l50:5.2f} ms  p99 {l99:5.2f} ms")


def bare_loop(rate_hz: float, seconds: float) -> dict:
    """The ``sim`` loop in real time with no observer at all (the baseline of ``observer_load``): its
    timing over ``seconds`` after 4 s of warm-up, and the overruns."""
    from myod.control.loop import CycleTiming

    config = with_backend(load_config(), "sim", rate_hz=rate_hz)
    loop = ControlLoop(config, create_backend(config))
    loop.run(duration_s=4.0)
    loop.stats.timing, overruns = CycleTiming(), loop.stats.overruns
    loop.run(duration_s=seconds)
    result = {"timing_ms": loop.stats.timing.summary_ms(), "overruns": loop.stats.overruns - overruns}
    loop.backend.close()
    return result


def _report_observers(quick: bool) -> None:
    """What watching costs the loop: every observer on, on the telemetry thread and (the control) on the
    loop's own; then the crowd (10 TUIs, 100 Foxglove clients)."""
    seconds = 4.0 if quick else 20.0
    print(f"Observers: sim in real time, Zenoh (a subscriber process), Foxglove (one client process subscribed to "
          f"every topic), MCAP recording; {seconds:g} s per run; ms p50 / p99 / max   target at 200 Hz, telemetry "
          "thread: observers <= 0.05 / 0.2, late p99 <= 0.5, latency p99 <= 1")
    for rate in (100, 200, 500):
        r = bare_loop(rate, seconds)
        t = r["timing_ms"]
        print(f"  {rate:3d} Hz, no observers    : late {_ms(t['late'])}  compute {_ms(t['compute'])}  overruns "
              f"{r['overruns']}")
        for thread, process in ((False, False), (True, False), (True, True)):
            r = observer_load(rate, seconds, thread=thread, recording_process=process)
            t = r["timing_ms"]
            where = "recording process" if process else "telemetry thread " if thread else "loop thread      "
            print(f"  {rate:3d} Hz, {where}: observers "
                  f"{_ms(t['observers'])}  late {_ms(t['late'])}  compute {_ms(t['compute'])}  overruns {r['overruns']}"
                  f"  dropped {r['dropped']}  state latency p50 / p99 {r['latency_ms'][0]:.2f} / {r['latency_ms'][1]:.2f}")
    crowd_s = 10.0 if quick else 60.0
    for priority in (None, 80):
        r = observer_load(200, crowd_s, tuis=10, foxglove_clients=100, realtime_priority=priority)
        t = r["timing_ms"]
        print(f"  200 Hz with 10 TUIs and 100 Foxglove clients, {crowd_s:g} s, "
              f"{'SCHED_FIFO 80' if r['realtime'] else 'normal scheduling'}: observers {_ms(t['observers'])}  late "
              f"{_ms(t['late'])}  overruns {r['overruns']} (target 0)  dropped {r['dropped']}  "
              f"Foxglove messages received {r.get('foxglove_messages')}")


def _ms(values: list[float]) -> str:
    return " / ".join(f"{v:.3f}" for v in values)


def main() -> None:
    import logging

    logging.disable(logging.CRITICAL)  # the runs' own events are not the figures
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    args = parser.parse_args()
    steps, repeats, seconds = (500, 1, 5.0) if args.quick else (5000, 5, 60.0)
    print("DEP step (best of %d, %d steps each)" % (repeats, steps))
    for n in (11, 32, 128):
        target = "   target <= 20 us" if n == 11 else ""
        print(f"  n = {n:3d}: {dep_step_us(n, steps, repeats):7.1f} us{target}")
    config = load_config()
    repeats = 1 if args.quick else 3
    print(f"lockstep, default config, {seconds:g} s simulated (median of {repeats})")
    print(f"  sim (in process):       {lockstep_rtf(with_backend(config, 'sim'), seconds, repeats):6.1f}x real time"
          "   target >= 50x")
    print(f"  sim-can (through CAN):  {lockstep_rtf(config, seconds / 4, repeats):6.1f}x real time")
    myoarm = load_config("configs/sim-myoarm.yaml")
    print(f"  MyoMuscle arm, sim:     {lockstep_rtf(with_backend(myoarm, 'sim'), seconds, repeats):6.1f}x real time"
          "   target >= 30x (configs/sim-myoarm.yaml: progressive springs, the shoulder in its cup)")
    print(f"  physics only:           {physics_rtf(config, seconds):6.1f}x real time   (MuJoCo 1 kHz, no Python)")
    rtf, in_daemon, render_s, mb_per_min = recording_and_render(seconds)
    print(f"  sim, recording to MCAP: {rtf:6.1f}x real time   target >= 40x ({mb_per_min:.1f} MB per simulated "
          f"minute; {in_daemon:.1f}x with the recording in the daemon's process)")
    print(f"myod render, a 10 s recording at 640x480, 30 fps: {render_s:.1f} s   target <= 60 s")
    _report_transports(config, args.quick)
    from drivers.motorboard import motor_board_bus_load

    mb_config = load_config("configs/motorboard-sim.yaml")
    print("Motor-board profile (the Myorobotics boards' API, host-side position loops)")
    print(f"  sim-motor lockstep:     {lockstep_rtf(mb_config, seconds / 4, repeats):6.1f}x real time")
    for rate in (100, 200):
        one, two = motor_board_bus_load(11, rate), motor_board_bus_load(6, rate)
        print(f"  {rate:3d} Hz: 11 motors on one bus {100 * one['load']:5.1f} %, split 5 + 6 over two buses "
              f"<= {100 * two['load']:5.1f} % each" + ("   target < 50 % at 200 Hz" if rate == 200 else ""))
    age_s = 5.0 if args.quick else 20.0
    print(f"Sample age in real time, two processes over TCP (myod sim), {age_s:g} s: newest sample -> command")
    for name, sim_config, run_config in (("myod profile", "configs/sim.yaml", "configs/sim-tcp.yaml"),
                                         ("motor-board", "configs/motorboard-sim.yaml", "configs/motorboard-tcp.yaml")):
        ages = two_process_sample_age(sim_config, run_config, age_s)  # [p50, p99] ms
        print(f"  {name:13s}: p50 {ages[0]:5.2f} ms  p99 {ages[1]:5.2f} ms"
              + ("   target p99 <= 2 ms (sample-driven: boards sample on Sync)" if name == "myod profile"
                 else "   (the boards report at their own 10 ms period)"))
    _report_kilohertz(args.quick)
    print("myod guard (motor-board profile): kill -9 of the daemon, three processes over TCP   target <= 100 ms")
    print(f"  longest command silence of any motor: {guard_take_over_ms():.0f} ms (the guard takes over after 50 ms)")
    _report_observers(args.quick)
    tui_s = 5.0 if args.quick else 30.0
    print(f"TUIs watching: myod run (default, real time) with 0, 1 and 3 headless TUIs (120x40, traces) for {tui_s:g} s")
    print("  overruns: " + ", ".join(f"{n} TUIs {tui_overruns(n, tui_s)}" for n in (0, 1, 3)))
    flood_s = 3.0 if args.quick else 10.0
    print(f"Operator request flood: myod run (default, real time) and a client sending 1000 parameter sets or resets/s "
          f"for {flood_s:g} s, 5 estops among them   target overruns <= 1 %, estop <= 20 ms")
    for kind in ("params", "reset"):
        flood = request_flood(flood_s, 1000.0, kind)
        print(f"  {kind:6s}: overruns {100 * flood['overrun_fraction']:5.2f} % of cycles   estop round trip (ms) {flood['estop_ms']}   "
          f"sent {flood['sent_per_s']:.0f}/s   answered ok {flood['answered']['ok']} refused {flood['answered']['err']}"
              f" {flood['answered']['errors'] or ''}   state messages {flood['state_messages_per_s']:.0f}/s   "
              f"{flood['log_lines']} log lines   final state {flood['final_state']}")


if __name__ == "__main__":
    main()
