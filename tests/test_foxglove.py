"""Foxglove: the arm in 3D with its well-known schemas, plots by muscle name and the events as a log,
in recordings (decoded as Foxglove decodes them: the standard ``mcap`` reader with its protobuf
decoder) and live from the daemon's WebSocket server (a real client in another process's place)."""

from __future__ import annotations

import base64
import json
import re
import signal
import struct
import subprocess
import sys
import time

import pytest
import yaml
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema as McapSchema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from conftest import REPO
from myod.backend import SIM_EPOCH_S
from myod.config import ConfigError, FoxgloveConfig
from myod.interfaces.foxglove_live import start_server
from myod.interfaces.foxglove_messages import tension_rgba
from myod.interfaces.record import read_attachments

MYOD = [sys.executable, "-m", "myod.cli"]
MUSCLES = 11
LINKS = {"scapula", "humeral_head", "upper_arm", "forearm", "hand"}


def _record(path, *args: str) -> None:
    proc = subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--duration", "3", "--no-zenoh",
                                  "--record", str(path), *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


class _JsonDecoders(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def _decoded(path) -> dict[str, list]:
    found: dict[str, list] = {}
    factories = [DecoderFactory(), _JsonDecoders()]
    with path.open("rb") as f:
        for _, channel, message, decoded in make_reader(f, decoder_factories=factories).iter_decoded_messages():
            found.setdefault(channel.topic.removeprefix("myod/arm/"), []).append((message.log_time, decoded))
    return found


def test_tension_colours_have_known_answers():
    alpha = 0.1
    r, g, b, _ = tension_rgba(-alpha, alpha)  # slack: blue
    assert b > 0.9 and r < 0.2 and g < 0.3
    r, g, b, _ = tension_rgba(0.0, alpha)  # pretension: green
    assert g > 0.7 and r < 0.2 and b < 0.3
    r, g, b, _ = tension_rgba(1 - alpha, alpha)  # full scale: red
    assert r > 0.9 and g < 0.1
    for edge in (-alpha, 0.0):  # no jump where the colour scale changes branch
        assert tension_rgba(edge - 1e-9, alpha) == pytest.approx(tension_rgba(edge + 1e-9, alpha), abs=1e-6)
    assert tension_rgba(float("nan"), alpha)[:3] == (0.5, 0.5, 0.5)


def test_a_recording_shows_the_arm_in_3d_with_tendons_coloured_by_tension(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path)
    topics = _decoded(path)
    states = {round(m["time"], 6): m for _, m in topics["state"]}
    alpha = yaml.safe_load(read_attachments(path)["config.yaml"])["sensors"]["alpha"]

    # Frame transforms of every link, at 20 Hz (every 5th cycle at 100 Hz), in epoch time from the
    # simulation epoch.
    tf = topics["tf"]
    assert len(tf) == -(-len(states) // 5)
    log_time, first = tf[0]
    assert {t.child_frame_id for t in first.transforms} == LINKS
    assert {t.parent_frame_id for t in first.transforms} == {"world"}
    assert abs(log_time / 1e9 - SIM_EPOCH_S) < 1.0
    assert first.transforms[0].timestamp.seconds == log_time // 1_000_000_000

    # The scene: 11 tendons as lines coloured as their springs read; the links' shapes once a second.
    scenes = topics["scene"]
    assert len(scenes) == len(tf)
    for log_time, update in scenes[::10]:
        tendons = next(e for e in update.entities if e.id == "tendons")
        assert tendons.frame_id == "world" and len(tendons.lines) == MUSCLES
        assert all(len(line.points) >= 2 for line in tendons.lines)
        state = states[round(log_time / 1e9 - SIM_EPOCH_S, 6)]
        for line, s in zip(tendons.lines, state["s"]):
            expected = tension_rgba(s, alpha)
            assert (line.color.r, line.color.g, line.color.b) == pytest.approx(expected[:3], abs=1e-3)
    with_links = [u for _, u in scenes if any(e.id.startswith("link/") for e in u.entities)]
    assert 3 <= len(with_links) <= 5
    links = {e.frame_id for e in with_links[0].entities if e.id.startswith("link/")}
    assert LINKS <= links and all(e.frame_locked for e in with_links[0].entities if e.id.startswith("link/"))

    # Plots by muscle name: the same numbers as the state's arrays.
    muscles = [m for _, m in topics["muscles"]]
    assert len(muscles) == len(states)
    last_state = list(states.values())[-1]
    assert muscles[-1][last_state["muscles"][3]]["s"] == last_state["s"][3]

    # The events as Foxglove logs, one per event.
    assert [log.name for _, log in topics["log"]] == [e["kind"] for _, e in topics["events"]]
    assert "INIT -> RUNNING" in topics["log"][0][1].message


def test_a_pendulum_scene_shows_its_weight_on_its_string(tmp_path):
    path = tmp_path / "pendulum.mcap"
    _record(path, "--scenario", "pendulum")
    topics = _decoded(path)
    _, update = topics["scene"][0]
    assert "link/scenario/weight" in {e.id for e in update.entities}
    tendons = next(e for e in update.entities if e.id == "tendons")
    assert len(tendons.lines) == MUSCLES + 1  # the string, after the muscles
    assert tendons.metadata[-1].value == "scenario/string" and tendons.lines[-1].color.r == pytest.approx(0.6)
    string, weight = tendons.lines[-1].points[-1], next(
        t for t in topics["tf"][0][1].transforms if t.child_frame_id == "scenario/weight").translation
    assert abs(string.z - weight.z) < 0.05  # the string ends at the weight


def test_the_live_server_names_its_key_when_its_port_is_taken():
    context, server = start_server(FoxgloveConfig(port=0), "arm")
    try:
        with pytest.raises(ConfigError, match=r"foxglove\.port: cannot serve Foxglove on 127\.0\.0\.1:\d+"):
            start_server(FoxgloveConfig(port=server.port), "arm")
    finally:
        server.stop()


def test_clients_that_offer_only_the_older_subprotocol_name_are_served_on_the_legacy_port():
    """The SDK's server answers ``foxglove.websocket.v1`` (what @foxglove/ws-protocol's FoxgloveClient and older
    Lichtblick offer) with HTTP 400; on ``foxglove.legacy_port`` the same client gets the server's info, its
    channels and their messages byte for byte, with the subprotocol it asked for."""
    import foxglove
    from websockets.exceptions import InvalidStatus

    context, server = start_server(FoxgloveConfig(port=0, legacy_port=0), "arm")
    try:
        with pytest.raises(InvalidStatus, match="400"):
            connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.websocket.v1"], open_timeout=10)
        channel = foxglove.Channel("myod/arm/state", message_encoding="json", context=context)
        with connect(f"ws://127.0.0.1:{server.legacy.port}", subprotocols=["foxglove.websocket.v1"],
                     open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.websocket.v1"
            assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
            subscriptions = _subscribe(ws, {"myod/arm/state"})
            payloads = []
            deadline = time.monotonic() + 20
            while not payloads and time.monotonic() < deadline:
                channel.log(b'{"schema": "myod.state/1"}', log_time=123)
                try:
                    message = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(message, bytes) and message[0] == 1:
                    subscription, log_time = struct.unpack_from("<IQ", message, 1)
                    payloads.append((subscriptions[subscription]["topic"], log_time, message[13:]))
        assert payloads[0] == ("myod/arm/state", 123, b'{"schema": "myod.state/1"}')
        for offered in (["foxglove.sdk.v1"], ["foxglove.websocket.v1", "foxglove.sdk.v1"]):  # today's clients too
            with connect(f"ws://127.0.0.1:{server.legacy.port}", subprotocols=offered, open_timeout=10) as ws:
                assert ws.subprotocol == "foxglove.sdk.v1"
                assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
    finally:
        server.stop()


def test_the_subprotocol_is_renamed_in_the_handshake_only():
    from myod.interfaces.foxglove_legacy import NEW, OLD, renamed

    request = (b"GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1, other\r\n"
               b"X-Note: foxglove.websocket.v1\r\n\r\n")
    assert renamed(request, OLD, NEW) == request.replace(b"Protocol: foxglove.websocket.v1", b"Protocol: foxglove.sdk.v1")
    assert renamed(b"sec-websocket-protocol: foxglove.websocket.v10\r\n\r\n", OLD, NEW).endswith(b"v10\r\n\r\n")


def _subscribe(ws, wanted: set[str]) -> dict[int, dict]:
    """Waits for the server to advertise ``wanted`` topics; subscribes to them. {subscription: channel}."""
    channels: dict[str, dict] = {}
    deadline = time.monotonic() + 20
    while not wanted <= set(channels) and time.monotonic() < deadline:
        message = ws.recv(timeout=10)
        if isinstance(message, str) and json.loads(message)["op"] == "advertise":
            channels.update({c["topic"]: c for c in json.loads(message)["channels"]})
    assert wanted <= set(channels), f"advertised: {sorted(channels)}"
    subscriptions = {i: channels[topic] for i, topic in enumerate(sorted(wanted))}
    ws.send(json.dumps({"op": "subscribe",
                        "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in subscriptions.items()]}))
    return subscriptions


def _decoder(channel: dict):
    data = base64.b64decode(channel["schema"])
    return DecoderFactory().decoder_for("protobuf", McapSchema(id=1, name=channel["schemaName"], encoding="protobuf",
                                                               data=data))


@pytest.mark.realtime
@pytest.mark.parametrize("subprotocols", [["foxglove.sdk.v1", "foxglove.websocket.v1"], ["foxglove.websocket.v1"]],
                         ids=["today's-name", "older-name-on-the-legacy-port"])
def test_a_foxglove_client_receives_the_live_scene_and_state(subprotocols):
    """As Foxglove's app connects today, and as a client that offers only the protocol's older name
    (@foxglove/ws-protocol's FoxgloveClient as it ships) connects to foxglove.legacy_port."""
    legacy = subprotocols == ["foxglove.websocket.v1"]
    proc = subprocess.Popen(MYOD + ["run", "--backend", "sim", "--no-zenoh", "--foxglove-port", "0"]
                            + (["--set", "foxglove.legacy_port=0"] if legacy else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        port = None
        wanted = r"foxglove\.websocket\.v1: ws://127\.0\.0\.1:(\d+)" if legacy else r"Foxglove: ws://127\.0\.0\.1:(\d+)"
        for line in proc.stderr:  # the port it got is logged
            found = re.search(wanted, line)
            if found:
                port = int(found[1])
                break
        assert port is not None, "the daemon never said where Foxglove is served"
        with connect(f"ws://127.0.0.1:{port}", subprotocols=subprotocols, open_timeout=10) as ws:
            subscriptions = _subscribe(ws, {"myod/arm/scene", "myod/arm/state", "myod/arm/tf"})
            by_topic: dict[str, list] = {}
            deadline = time.monotonic() + 30
            while (len(by_topic.get("myod/arm/scene", [])) < 3 or len(by_topic.get("myod/arm/state", [])) < 10) \
                    and time.monotonic() < deadline:
                message = ws.recv(timeout=10)
                if isinstance(message, bytes) and message[0] == 1:  # a message: subscription, time, payload
                    subscription, log_time = struct.unpack_from("<IQ", message, 1)
                    channel = subscriptions[subscription]
                    by_topic.setdefault(channel["topic"], []).append((log_time, channel, message[13:]))
        scene_time, channel, payload = by_topic["myod/arm/scene"][-1]
        update = _decoder(channel)(payload)
        tendons = next(e for e in update.entities if e.id == "tendons")
        assert len(tendons.lines) == MUSCLES
        state_time, _, payload = by_topic["myod/arm/state"][-1]
        state = json.loads(payload)
        assert state["schema"] == "myod.state/1" and len(state["muscles"]) == MUSCLES and state["state"] == "RUNNING"
        assert abs(state_time / 1e9 - time.time()) < 60  # live: wall-clock epoch times
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err


def test_the_live_log_panel_gets_info_and_above_and_the_recording_every_event():
    """A tendon hovering at the release level logs DEBUG release_blocked lines: 81 % of the live log once."""
    import logging

    from myod.config import load_config
    from myod.control.loop import ControlLoop
    from myod.events import Event
    from myod.interfaces.foxglove_live import FoxgloveLive
    from myod.interfaces.messages import MessageBuilder
    from myod.registry import create_backend

    config = load_config(settings=["backend.name=sim", "foxglove.port=0"])
    backend = create_backend(config)
    context, server = start_server(config.foxglove, config.robot)
    try:
        live = FoxgloveLive(config, MessageBuilder(ControlLoop(config, backend)), context, server)
        sent = []

        class Sink:
            def log(self, payload, log_time) -> None:
                sent.append(payload)
        topic = next(t for t in live._channels if t.endswith("log"))
        live._channels[topic] = Sink()
        for level in (logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR):
            live.on_event(Event(1.0, "release_blocked" if level == logging.DEBUG else "state", "x", level=level))
        assert len(sent) == 3
    finally:
        server.stop()
        backend.close()
