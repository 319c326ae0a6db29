"""Foxglove live: a WebSocket server in the daemon (the maintained ``foxglove-sdk``), an observer of the
loop that serves the very topics a recording holds (``myod.interfaces.foxglove_messages``) and the
state, so one Foxglove layout opens both. docs/foxglove.md.

State and muscles go out at ``foxglove.plot_hz``, the scene at ``scene_hz``: rates for eyes (the
recording holds every cycle). Nothing is built for a topic no client subscribes to; the server's own queue drops the oldest
messages of a slow client, so a client never holds the loop up.
"""

from __future__ import annotations

import json
import logging
import time

import foxglove

from myod.config import ConfigError, FoxgloveConfig
from myod.control.observer import Cycle, Observer
from myod.events import Event
from myod.interfaces import messages
from myod.interfaces.foxglove_legacy import LegacySubprotocolBridge
from myod.interfaces.foxglove_messages import TOPICS
from myod.interfaces.messages import MessageBuilder

log = logging.getLogger("myod.foxglove")
_STATE_SCHEMA = foxglove.Schema(name=messages.STATE, encoding="jsonschema",
                                data=json.dumps(messages.SCHEMAS[messages.STATE]).encode())


class LiveServer:
    """The SDK's server and, where ``foxglove.legacy_port`` asks for it, the port for clients that offer only
    the protocol's older name (``myod.interfaces.foxglove_legacy``)."""

    def __init__(self, sdk: foxglove.WebSocketServer, legacy: LegacySubprotocolBridge | None = None) -> None:
        self.sdk, self.legacy = sdk, legacy

    @property
    def port(self) -> int:
        return self.sdk.port

    def stop(self) -> None:
        if self.legacy is not None:
            self.legacy.stop()
        self.sdk.stop()


def start_server(config: FoxgloveConfig, robot: str) -> tuple[foxglove.Context, LiveServer]:
    """The server on ``config.host:config.port`` (and ``legacy_port``); a port in use is a config error
    naming its key."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=f"myod {robot}", host=config.host, port=config.port, context=context)
    except Exception as exc:  # the SDK raises its own error type for a bind failure
        raise ConfigError(f"foxglove.port: cannot serve Foxglove on {config.host}:{config.port} ({exc}); "
                          "pick another with myod run --foxglove-port PORT") from None
    log.info("Foxglove: ws://%s:%d (open it in Foxglove: Open connection, Foxglove WebSocket)",
             config.host, server.port)
    if config.legacy_port is None:
        return context, LiveServer(server)
    upstream = ("127.0.0.1" if config.host in ("0.0.0.0", "::") else config.host, server.port)
    try:
        legacy = LegacySubprotocolBridge(config.host, config.legacy_port, upstream)
    except OSError as exc:
        server.stop()
        raise ConfigError(f"foxglove.legacy_port: cannot listen on {config.host}:{config.legacy_port} ({exc}); "
                          "pick another, or null for none") from None
    log.info("Foxglove, for clients that offer only the subprotocol foxglove.websocket.v1: ws://%s:%d",
             config.host, legacy.port)
    return context, LiveServer(server, legacy)


class FoxgloveLive(Observer):
    """Serves the loop's cycles and events; every topic is advertised from the start (the scene only
    where the backend has one), and built only while some client subscribes to it."""

    def __init__(self, config, builder: MessageBuilder, context: foxglove.Context, server: LiveServer) -> None:
        self.builder, self.server = builder, server
        self.context = context  # the channels are advertised only while their context lives
        self.epoch_s = time.time()  # robot time 0 as wall-clock time, fixed again at the first cycle
        self._first = True
        self._plot_every = max(1, round(config.rate_hz / config.foxglove.plot_hz))
        topics = {"state": (_STATE_SCHEMA, "json"), **TOPICS}
        if not builder.has_scene:
            del topics["tf"], topics["scene"]
        self._channels = {topic: foxglove.Channel(f"myod/{config.robot}/{topic}", schema=schema,
                                                  message_encoding=encoding, context=context)
                          for topic, (schema, encoding) in topics.items()}

    @property
    def port(self) -> int:
        return self.server.port

    def _ns(self, t: float) -> int:
        return round((self.epoch_s + t) * 1e9)

    def _watched(self, *topics: str) -> bool:
        return any(topic in self._channels and self._channels[topic].has_sinks() for topic in topics)

    def on_cycle(self, cycle: Cycle) -> None:
        t = cycle.measurement.time
        if self._first:
            self._first, self.epoch_s = False, time.time() - t
        ns = self._ns(t)
        if cycle.index % self._plot_every == 0:
            if self._watched("state"):
                self._channels["state"].log(self.builder.state(cycle), log_time=ns)
            if self._watched("muscles"):
                self._channels["muscles"].log(self.builder.muscles_json(cycle), log_time=ns)
        fox = self.builder.foxglove
        if fox.scene_due(cycle) and self._watched("tf", "scene"):
            for topic, payload in fox.scene(cycle, self.builder.scene(cycle), ns):
                self._channels[topic].log(payload, log_time=ns)

    def on_event(self, event: Event) -> None:
        """INFO and above: the log panel is for people (a tendon hovering at the release level made 81 % of it
        DEBUG "release_blocked" lines); the recording keeps every event."""
        if event.level < logging.INFO:
            return
        ns = self._ns(event.time)
        topic, payload = self.builder.foxglove.log(event, ns)
        self._channels[topic].log(payload, log_time=ns)

    def stop(self) -> None:
        self.server.stop()
