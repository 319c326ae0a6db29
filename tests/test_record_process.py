"""The recording in a process of its own (``myod.interfaces.record_process``): it writes what the daemon
would have written itself, message for message; the cycle record is exact; a recording's process that
fails or vanishes is named, never silent; it outlives a killed daemon and closes the file properly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from conftest import CHANGING_SCENARIOS, MYOD, make_config, recorded_lockstep, summary_of, wait_for, with_changing_scenario
from myod.backend import SIM_EPOCH_S, Command, Measurement, Replica
from myod.control.loop import ControlLoop
from myod.control.observer import Cycle, WatchdogFlags
from myod.interfaces.messages import MessageBuilder
from myod.interfaces.record import LoopRecorder, read_messages
from myod.interfaces.record_process import CycleCodec, RecordingProcess, RecordingProcessError
from myod.registry import create_backend

ALWAYS = ("--set", "process.recording_process=always")  # real time records in the daemon by default

@pytest.mark.parametrize("scenario", [None, *CHANGING_SCENARIOS])
def test_the_recordings_process_writes_what_the_daemon_would(tmp_path, direct_data, scenario):
    """Every message (state, controller, snapshot, events, ground truth of a string shortened and of a
    hand that grabs and lets go) the same from the process as from the daemon's own thread, fed from the
    loop's thread (lockstep) and from the telemetry thread (real time)."""
    config = with_changing_scenario(tmp_path, make_config(direct_data, seed=3), scenario)
    daemon = recorded_lockstep(tmp_path, config, "daemon.mcap", threaded=False)
    topics = {topic for topic, _, _ in daemon}
    assert {t.split("/")[-1] for t in topics} >= {"state", "ground_truth", "controller", "snapshot", "events"}
    for threaded in (False, True):
        other = recorded_lockstep(tmp_path, config, f"process-{threaded}.mcap", threaded=threaded, in_process=True)
        assert len(other) == len(daemon), threaded
        for topic in topics:
            assert [m for t, _, m in other if t == topic] == [m for t, _, m in daemon if t == topic], (threaded, topic)
    truths = [m for t, _, m in daemon if t.endswith("/ground_truth")]
    assert len({tuple(m["tip_position_m"]) for m in truths}) > 300  # the arm moved
    if scenario == "handshake":
        assert {m["hand_holding"] for m in truths} == {True, False}


def test_the_scene_crosses_exactly(tmp_path, direct_data):
    """Foxglove's scene (protobuf, not JSON: the test above does not read it) the same bytes."""
    config = make_config(direct_data, seed=5)

    def scenes(how: str) -> list[bytes]:
        path = tmp_path / f"{how}.mcap"
        loop = ControlLoop(config, create_backend(config))
        builder = MessageBuilder(loop)
        loop.add_observer(LoopRecorder(path, config, loop, builder, SIM_EPOCH_S) if how == "daemon" else
                          RecordingProcess(str(path), config, loop, builder, loop.backend.replica(), SIM_EPOCH_S))
        loop.run(duration_s=1.0, lockstep=True)
        loop.stop_observers()
        loop.backend.close()
        with path.open("rb") as f:
            return [m.data for _, channel, m in make_reader(f).iter_messages() if channel.topic.endswith(("/scene", "/tf"))]

    daemon = scenes("daemon")
    assert len(daemon) >= 40 and scenes("process") == daemon


def _cycle(rng, n: int, connected: np.ndarray, with_y: bool) -> Cycle:
    k = int(connected.sum())
    x = rng.normal(size=n)
    x[2] = np.nan  # a muscle without a reading
    return Cycle(
        index=int(rng.integers(0, 10**9)), measurement=Measurement(float(rng.uniform(0, 1e5)), rng.normal(size=n),
                                                                    rng.normal(size=n), x, rng.random(n) > 0.3),
        y=rng.normal(size=k) if with_y else None, command=Command(rng.uniform(-1, 1, n)), state="PAUSED",
        reason="paused by a client", controlling=not with_y, params={"kappa": 0.4, "tau": 40.0, "r": 0.1},
        flags=WatchdogFlags(rng.random(n) > 0.5, rng.random(n) > 0.5, rng.random(n) > 0.5),
        reflexes=int(rng.integers(0, 1000)), overruns=int(rng.integers(0, 1000)),
        invalid_cycles=int(rng.integers(0, 1000)), nudge=rng.normal(size=k) if with_y else None)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


@pytest.mark.parametrize("with_y", [True, False])
def test_a_cycle_record_decodes_to_the_same_cycle(with_y):
    rng = np.random.default_rng(7)
    connected = np.array([True] * 9 + [False, True])
    codec = CycleCodec(11, connected)
    for _ in range(20):
        cycle = _cycle(rng, 11, connected, with_y)
        tension = rng.normal(size=11) if with_y else None
        observation = rng.normal(size=91)
        row = codec.encode(cycle, tuple(cycle.params.values()), 1797600000.123456, 0.066 if with_y else None,
                           tension, observation)
        decoded, extra = codec.decode(row, tuple(cycle.params), cycle.state, cycle.reason)
        assert _same(decoded, cycle)
        assert extra["wall_time"] == 1797600000.123456 and extra["kappa_c"] == (0.066 if with_y else None)
        assert _same(extra["tension"], tension) and _same(extra["observation"], observation)


class _NoArm(Replica):
    """A replica that cannot be built in the other process."""

    def start(self) -> None:
        raise ValueError("no arm model here")


def _recording_run(tmp_path, direct_data, replica=None) -> tuple[ControlLoop, RecordingProcess]:
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    recorder = RecordingProcess(str(tmp_path / "r.mcap"), config, loop, MessageBuilder(loop),
                                replica or loop.backend.replica(), SIM_EPOCH_S)
    loop.add_observer(recorder)
    return loop, recorder


def test_a_recordings_process_that_cannot_start_says_why(tmp_path, direct_data):
    loop, recorder = _recording_run(tmp_path, direct_data, _NoArm())
    with pytest.raises(RecordingProcessError, match="no arm model here"):
        try:
            loop.run(duration_s=5.0, lockstep=True)  # the pipe fills: the loop finds the process gone
        finally:
            loop.stop_observers()
            loop.backend.close()


def test_a_recordings_process_killed_mid_run_ends_a_lockstep_run_naming_it(tmp_path, direct_data):
    """Lockstep must record every cycle: a run whose recording's process was killed stops with why."""
    loop, recorder = _recording_run(tmp_path, direct_data)
    loop.run(duration_s=1.0, lockstep=True)
    recorder.process.kill()
    recorder.process.join(10)
    with pytest.raises(RecordingProcessError, match=r"exit code -9.*killed\?"):
        try:
            loop.run(duration_s=5.0, lockstep=True)
        finally:
            with pytest.raises(RecordingProcessError):
                loop.stop_observers()
            loop.backend.close()


def _states(path) -> list[dict]:
    return [m for topic, _, m in read_messages(path) if topic == "myod/arm/state"]


@pytest.mark.realtime
def test_a_killed_daemons_recording_is_closed_by_its_process(tmp_path):
    """SIGKILL of the daemon: its recording's process writes what it was handed and the summary; the
    standard reader finds a complete file, every cycle up to the kill, none twice."""
    path = tmp_path / "killed.mcap"
    proc = _recording_daemon(path, 100_000)
    try:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        # The recording's process ends by itself (EOF on its pipe) and closes the file.
        assert wait_for(lambda: _complete(path), timeout=30, step=0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if _group_alive(proc.pid) else None
    states = _states(path)
    seqs = [s["seq"] for s in states]  # in order, none twice (a busy machine's telemetry may drop some, counted)
    assert len(states) >= 100 and seqs == sorted(set(seqs)) and seqs[0] == 1


def _recording_daemon(path, until_bytes: int) -> subprocess.Popen:
    """``myod run`` in real time in a session of its own, recording through the process, once ``path``
    holds ``until_bytes`` (however long a busy machine takes to get there)."""
    proc = subprocess.Popen(MYOD + ["run", "--backend", "sim", "--no-zenoh", "--record", str(path), *ALWAYS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    if not wait_for(lambda: proc.poll() is None and path.exists() and path.stat().st_size > until_bytes,
                    timeout=120, step=0.2):
        proc.kill()
        raise AssertionError(f"the daemon did not record {until_bytes} bytes (exit code {proc.poll()})")
    return proc


def _complete(path) -> bool:
    try:
        with path.open("rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:  # noqa: BLE001 - still being written
        return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.realtime
def test_ctrl_c_to_the_whole_group_still_records_the_ramp(tmp_path):
    """A terminal's Ctrl-C reaches every process of the group: the recording's process ignores it and
    records the daemon's ramp to the safe posture to its last cycle."""
    path = tmp_path / "ctrl-c.mcap"
    proc = _recording_daemon(path, 50_000)
    try:
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert "stopped by SIGINT" in err
    states = _states(path)
    seqs = [s["seq"] for s in states]
    assert seqs == sorted(set(seqs))
    summary = summary_of(out)  # every cycle the daemon ran, but those telemetry dropped (counted)
    assert len(states) == int(summary["steps"]) - int(summary["telemetry_dropped"]), summary
    last = states[-1]
    assert (last["state"], last["reason"]) == ("SAFE_HOLD", "shutdown"), json.dumps(last)[:300]
    assert time.time() - last["stamp"] < 120


SEVERAL_CPUS = len(os.sched_getaffinity(0)) > 1
# ``myod`` pinned to one CPU, as ``taskset -c 0`` or a container's limit would have it (the pin is inherited).
ON_ONE_CPU = [sys.executable, "-c", "import os, sys; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); "
              "os.execv(sys.executable, [sys.executable, '-m', 'myod.cli', *sys.argv[1:]])"]


@pytest.mark.parametrize("setting, cpus, in_process", [
    (None, None, SEVERAL_CPUS), ("never", None, False), ("always", None, True),
    (None, 1, False), ("always", 1, True)])
def test_which_runs_record_in_a_process_of_their_own(tmp_path, setting, cpus, in_process):
    """Lockstep records in a process by default where it may use a second CPU (it is faster there);
    pinned to one CPU it records in the daemon; ``never`` keeps it there, ``always`` moves it out."""
    path = tmp_path / "run.mcap"
    extra = [] if setting is None else ["--set", f"process.recording_process={setting}"]
    myod = MYOD if cpus is None else ON_ONE_CPU
    proc = subprocess.run(myod + ["run", "--backend", "sim", "--lockstep", "--duration", "0.5", "--no-zenoh",
                                  "--record", str(path), *extra], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert ("from a process of its own" in proc.stderr) == in_process
    assert len(_states(path)) == int(summary_of(proc.stdout)["steps"])


def test_a_bad_recording_process_setting_is_refused_naming_the_key(tmp_path):
    proc = subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--duration", "0.5", "--no-zenoh",
                                  "--record", str(tmp_path / "r.mcap"), "--set", "process.recording_process=yes"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "process.recording_process" in proc.stderr, proc.stderr[-1000:]
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.realtime
def test_a_robot_without_a_simulator_in_the_daemon_is_recorded_by_the_process_too(tmp_path):
    """The boards over TCP (``myod sim`` in another process, as a real robot would be): no ground truth or
    scene in the daemon, so the replica is the empty one; every cycle's state is in the file."""
    import yaml

    from conftest import REPO, free_port, wait_for_port

    port = free_port()
    config = yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text())
    config["backend"]["options"]["bus_kwargs"]["port"] = port
    config["backend"]["options"]["host_timeout_ms"] = 1000  # a loaded machine's stall is not this test's subject
    daemon_config = tmp_path / "daemon.yaml"
    daemon_config.write_text(yaml.safe_dump(config))
    path = tmp_path / "tcp.mcap"
    sim = subprocess.Popen(MYOD + ["sim", "--listen", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        run = subprocess.run(MYOD + ["run", "--config", str(daemon_config), "--duration", "3", "--no-zenoh",
                                     "--record", str(path), *ALWAYS], capture_output=True, text=True, timeout=120)
    finally:
        sim.terminate()
        sim.communicate(timeout=30)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "from a process of its own" in run.stderr
    topics = {topic for topic, _, _ in read_messages(path)}
    assert "myod/arm/ground_truth" not in topics and "myod/arm/controller" in topics
    summary = summary_of(run.stdout)  # every cycle, but those telemetry dropped (a busy machine), counted
    assert len(_states(path)) == int(summary["steps"]) - int(summary["telemetry_dropped"]), summary


@pytest.mark.parametrize("option, backend", [("--record", "sim"), ("--can-log", "sim-can")])
@pytest.mark.parametrize("where, said", [("missing/run.mcap", "there is no directory"), (".", "is a directory")])
def test_a_recording_that_cannot_be_written_is_refused_before_the_run(tmp_path, option, backend, where, said):
    """The recording's process (or the CAN log's writer) would only find out once the run is under way, or
    with a traceback: the path is checked first, exit 2 naming the option."""
    path = tmp_path / where
    proc = subprocess.run(MYOD + ["run", "--backend", backend, "--lockstep", "--duration", "0.5", "--no-zenoh",
                                  option, str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and option in proc.stderr and said in proc.stderr, proc.stderr[-1000:]
    assert "running arm" not in proc.stderr and "Traceback" not in proc.stderr
