"""Recordings: MCAP with a JSON Schema per channel and the config attached; a killed writer keeps all
but its last chunk; a remote recorder over Zenoh."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import yaml
from mcap.reader import make_reader

import pytest

from conftest import REPO, free_port, not_about_timing, wait_for, wait_for_port
from myod.backend import SIM_EPOCH_S
from myod.interfaces.record import read_attachments, read_messages

MYOD = [sys.executable, "-m", "myod.cli"]


def test_run_records_every_channel_with_schemas_and_the_config(tmp_path):
    path = tmp_path / "run.mcap"
    proc = subprocess.run(MYOD + ["run", "--duration", "2", "--lockstep", "--no-zenoh", "--seed", "4",
                                  "--record", str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with path.open("rb") as f:  # a complete file: the standard reader with its summary
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {t: s.name for t, s in topics.items()} == {
        "myod/arm/state": "myod.state/1", "myod/arm/controller": "myod.controller/1", "myod/arm/events": "myod.event/1",
        "myod/arm/ground_truth": "myod.ground_truth/1", "myod/arm/snapshot": "myod.snapshot/1",
        "myod/arm/muscles": "myod.muscles/1",  # Foxglove's, below: its well-known schemas
        "myod/arm/tf": "foxglove.FrameTransforms", "myod/arm/scene": "foxglove.SceneUpdate", "myod/arm/log": "foxglove.Log"}
    assert all(s.encoding == "jsonschema" and json.loads(s.data)["type"] == "object" for s in topics.values()
               if not s.name.startswith("foxglove."))
    messages = list(read_messages(path))
    states = [m for topic, _, m in messages if topic == "myod/arm/state"]
    truths = [m for topic, _, m in messages if topic == "myod/arm/ground_truth"]
    assert len(states) == len(truths) == 320  # 2 s + the shutdown ramp, at 100 Hz
    assert [s["seq"] for s in states] == list(range(1, 321))
    assert len(truths[0]["tip_position_m"]) == 3
    config = yaml.safe_load(read_attachments(path)["config.yaml"])
    assert config["seed"] == 4 and config["robot"] == "arm"  # the effective config, overrides included
    assert {index.compression for index in summary.chunk_indexes} == {"zstd"}
    with path.open("rb") as f:  # lockstep: epoch times from the documented simulation epoch, reproducible
        first = next(m for _, channel, m in make_reader(f).iter_messages() if channel.topic == "myod/arm/state")
    assert first.log_time == round((SIM_EPOCH_S + states[0]["time"]) * 1e9)


@pytest.mark.realtime
def test_a_killed_recording_keeps_all_but_its_last_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(MYOD + ["run", "--backend", "sim", "--no-zenoh", "--record", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def states_so_far() -> int:  # the file as a reader sees it while it is written (complete chunks)
        try:
            return sum(topic == "myod/arm/state" for topic, _, _ in read_messages(path))
        except Exception:  # noqa: BLE001 - not even its header yet
            return 0

    # Killed once 250 states (2.5 s) are in complete chunks, however long a busy machine took to get there.
    assert wait_for(lambda: proc.poll() is None and states_so_far() >= 250, timeout=120, step=0.5), proc.poll()
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    states = [m for topic, _, m in read_messages(path) if topic == "myod/arm/state"]
    assert len(states) >= 250  # what was complete before the kill is kept
    assert [s["seq"] for s in states] == list(range(1, len(states) + 1))  # nothing lost in between
    assert "config.yaml" in read_attachments(path)
    with path.open("rb") as f:  # the standard reader too: a valid MCAP file up to its last chunk
        read = list(make_reader(f).iter_messages())
    standard = [(m.log_time, json.loads(m.data)) for _, channel, m in read if channel.topic == "myod/arm/state"]
    assert [m["seq"] for _, m in standard] == [s["seq"] for s in states]
    assert abs(standard[-1][0] / 1e9 - time.time()) < 120  # a real-time run: wall-clock epoch times
    schemas = {channel.topic: schema.name for schema, channel, _ in read}  # Foxglove's, in the cut file too
    assert {schemas["myod/arm/tf"], schemas["myod/arm/scene"], schemas["myod/arm/log"]} == {
        "foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"}


@pytest.mark.realtime
def test_remote_recorder_over_zenoh(tmp_path):
    port = free_port()
    config = not_about_timing(yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()))
    config["zenoh"] = {"listen": [f"tcp/127.0.0.1:{port}"]}
    config_path = tmp_path / "daemon.yaml"
    config_path.write_text(yaml.safe_dump(config))
    daemon = subprocess.Popen(MYOD + ["run", "--config", str(config_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_port(port)
        path = tmp_path / "remote.mcap"
        rec = subprocess.run(MYOD + ["record", str(path), "--connect", f"tcp/127.0.0.1:{port}", "--duration", "3"],
                             capture_output=True, text=True, timeout=60)
        assert rec.returncode == 0, rec.stderr
    finally:
        daemon.terminate()
        daemon.communicate(timeout=30)
    messages = list(read_messages(path))
    topics = [topic for topic, _, _ in messages]
    # 3 s at 100 Hz is 300 states on a quiet machine; a busy one's loop skips cycles. In order, either way.
    seqs = [m["seq"] for topic, _, m in messages if topic == "myod/arm/state"]
    assert len(seqs) >= 100 and seqs == sorted(seqs) and "myod/arm/ground_truth" in topics, len(seqs)
    assert "myod/arm/controller" in topics
    assert yaml.safe_load(read_attachments(path)["config.yaml"])["backend"]["name"] == "sim-can"


def test_with_zenoh_and_recording_each_message_is_serialised_once_per_cycle(tmp_path, direct_data, monkeypatch):
    """``myod run``'s observers (myod.cli.run.observers: Zenoh, status, recording) share one message builder:
    200 cycles serialise 200 state messages in the daemon, not 400 (the recording's own process builds the
    file's: lockstep records there), and what a Zenoh subscriber receives is the recording's message byte
    for byte, one seq for both."""
    from types import SimpleNamespace

    from conftest import make_config, plain_session, wait_for
    from myod.interfaces import messages
    from myod.registry import create_backend
    from myod.cli.run import observers
    from myod.control.loop import ControlLoop
    from myod.interfaces.zenoh_api import open_session

    port = free_port()
    config = make_config(direct_data, **{"zenoh.listen": [f"tcp/127.0.0.1:{port}"]})
    serialised = []
    real_dumps = messages._dumps

    def counting(obj, *a, **k):
        serialised.append(obj["schema"])
        return real_dumps(obj, *a, **k)

    monkeypatch.setattr(messages, "_dumps", counting)
    loop = ControlLoop(config, create_backend(config))
    path = tmp_path / "both.mcap"
    observers(loop, config, open_session(config.zenoh), SimpleNamespace(record=str(path), lockstep=True))
    client = plain_session(port)
    published = []
    client.declare_subscriber("myod/arm/state", lambda s: published.append(s.payload.to_string()))
    try:
        assert wait_for(lambda: any(r.ok for r in client.liveliness().get("myod/arm/alive", timeout=0.5)))
        time.sleep(0.5)  # the subscription reaches the daemon's side
        loop.run(duration_s=2.0, lockstep=True)
        assert wait_for(lambda: len(published) >= 150)
    finally:
        loop.stop_observers()
        loop.backend.close()
        client.close()
    assert serialised.count(messages.STATE) == 200
    assert serialised.count(messages.GROUND_TRUTH) == 200  # the simulator's truth: once for both too
    recorded = {m["seq"]: m for topic, _, m in read_messages(path) if topic.endswith("/state")}
    assert sorted(recorded) == list(range(1, 201))
    for text in published:
        message = json.loads(text)
        assert message == recorded[message["seq"]]
