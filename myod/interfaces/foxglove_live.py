"""Foxglove live: a WebSocket server in the daemon (the maintained ``foxglove-sdk``), an observer of the
loop that serves the very topics a recording holds (``myod.interfaces.foxglove_messages``) and the
state, so one Foxglove layout opens both. docs/foxglove.md.

Nothing is built for a topic no client subscribes to; the server's own queue drops the oldest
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
from myod.interfaces.foxglove_messages import MUSCLES_SCHEMA
from myod.interfaces.messages import MessageBuilder

log = logging.getLogger("myod.foxglove")
_STATE_SCHEMA = foxglove.Schema(name=messages.STATE, encoding="jsonschema",
                                data=json.dumps(messages.SCHEMAS[messages.STATE]).encode())


def start_server(config: FoxgloveConfig, robot: str) -> tuple[foxglove.Context, foxglove.WebSocketServer]:
    """The server on ``config.host:config.port``; a port in use is a config error naming the key."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=f"myod {robot}", host=config.host, port=config.port, context=context)
    except Exception as exc:  # the SDK raises its own error type for a bind failure
        raise ConfigError(f"foxglove.port: cannot serve Foxglove on {config.host}:{config.port} ({exc}); "
                          "pick another with myod run --foxglove-port PORT") from None
    log.info("Foxglove: ws://%s:%d (open it in Foxglove: Open connection, Foxglove WebSocket)",
             config.host, server.port)
    return context, server


class FoxgloveLive(Observer):
    def __init__(self, config, builder: MessageBuilder, context: foxglove.Context,
                 server: foxglove.WebSocketServer) -> None:
        self.builder, self.context, self.server = builder, context, server
        self.prefix = f"myod/{config.robot}"
        self.epoch_s = time.time()  # robot time 0 as wall-clock time, fixed at the first cycle
        self._first = True
        self._channels: dict[str, foxglove.Channel] = {}

    @property
    def port(self) -> int:
        return self.server.port

    def _channel(self, topic: str, schema: foxglove.Schema, encoding: str) -> foxglove.Channel:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove.Channel(f"{self.prefix}/{topic}", schema=schema,
                                                               message_encoding=encoding, context=self.context)
        return channel

    def _ns(self, t: float) -> int:
        return round((self.epoch_s + t) * 1e9)

    def on_cycle(self, cycle: Cycle) -> None:
        t = cycle.measurement.time
        if self._first:
            self._first, self.epoch_s = False, time.time() - t
        ns = self._ns(t)
        state = self._channel("state", _STATE_SCHEMA, "json")
        if state.has_sinks():
            state.log(self.builder.state(cycle).encode(), log_time=ns)
        muscles = self._channel("muscles", MUSCLES_SCHEMA, "json")
        if muscles.has_sinks():
            muscles.log(self.builder.muscles_json(cycle), log_time=ns)
        fox = self.builder.foxglove
        scene = self.builder.scene(cycle) if fox.scene_due(cycle) else None
        if scene is not None:
            for topic, schema, encoding, payload in fox.scene(cycle, scene, ns):
                self._channel(topic, schema, encoding).log(payload, log_time=ns)

    def on_event(self, event: Event) -> None:
        topic, schema, encoding, payload = self.builder.foxglove.log(event, self._ns(event.time))
        self._channel(topic, schema, encoding).log(payload, log_time=self._ns(event.time))

    def stop(self) -> None:
        self.server.stop()
