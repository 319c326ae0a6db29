"""The daemon's Zenoh interface: state, controller and events out; params and cmd in; liveliness.

Key expressions (docs/zenoh-api.md; clients in other languages depend on them), ``<robot>`` from the
config: ``myod/<robot>/state``, ``/controller``, ``/events``, ``/params`` (queryable), ``/cmd``
(queryable), ``/alive`` (liveliness token). Payloads are UTF-8 JSON with a ``schema`` field.

Never in the robot's way: publishers use congestion control DROP (a slow or dead subscriber loses
messages, the loop loses nothing); query callbacks on Zenoh's threads only parse, validate and queue
work for the loop (``ControlLoop.submit``), and the reply is sent when the loop has carried it out.
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import Future
from pathlib import Path

import yaml
import zenoh

from myod import params
from myod.config import Config, ConfigError, ZenohConfig
from myod.events import Event
from myod.loop import ControlLoop, Cycle
from myod.messages import MessageBuilder

log = logging.getLogger(__name__)

PARAMS_SCHEMA = "myod.params/1"
CMD_SCHEMA = "myod.cmd_reply/1"
ERROR_SCHEMA = "myod.error/1"


def session_config(zc: ZenohConfig) -> zenoh.Config:
    """Our defaults are safe: multicast scouting off always, loopback unless configured otherwise."""
    if zc.config_file:
        path = Path(zc.config_file)
        if not path.is_file():
            raise ConfigError(f"zenoh.config_file: no such file {path}")
        config = zenoh.Config.from_file(str(path))
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(zc.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(zc.listen))
    config.insert_json5("connect/endpoints", json.dumps(zc.connect))
    return config


def error_payload(message: str) -> str:
    return json.dumps({"schema": ERROR_SCHEMA, "error": message})


class ZenohInterface:
    def __init__(self, config: Config, loop: ControlLoop) -> None:
        self.config = config
        self.loop = loop
        self.prefix = f"myod/{config.robot}"
        self.session = zenoh.open(session_config(config.zenoh))
        try:
            drop = zenoh.CongestionControl.DROP
            self._state = self.session.declare_publisher(f"{self.prefix}/state", congestion_control=drop)
            self._controller = self.session.declare_publisher(f"{self.prefix}/controller", congestion_control=drop)
            self._events = self.session.declare_publisher(f"{self.prefix}/events", congestion_control=drop)
            self._truth = self.session.declare_publisher(f"{self.prefix}/ground_truth", congestion_control=drop)
            self._snapshot = self.session.declare_publisher(f"{self.prefix}/snapshot", congestion_control=drop)
            self._config = self.session.declare_queryable(f"{self.prefix}/config", self._on_config)
            self._params = self.session.declare_queryable(f"{self.prefix}/params", self._on_params)
            self._cmd = self.session.declare_queryable(f"{self.prefix}/cmd", self._on_cmd)
            self._alive = self.session.liveliness().declare_token(f"{self.prefix}/alive")
        except BaseException:
            self.session.close()
            raise
        self._decimation = config.zenoh.state_decimation
        self._controller_every = max(1, round(config.rate_hz / config.zenoh.controller_hz))
        self.messages = MessageBuilder(loop)
        self._has_truth = loop.backend.ground_truth() is not None
        self._config_yaml = yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
        loop.events.listeners.append(self._on_event)
        log.info("zenoh: %s on %s", self.prefix, ", ".join(config.zenoh.listen + config.zenoh.connect))

    # -- out -----------------------------------------------------------------------------------------
    def on_cycle(self, cycle: Cycle) -> None:
        if cycle.index % self._decimation == 0:
            self._state.put(self.state_message(cycle))
            truth = self.messages.ground_truth() if self._has_truth else None
            if truth is not None:
                self._truth.put(truth)
        if cycle.index % self._controller_every == 0:
            self._controller.put(self.controller_message())
        if self.messages.snapshot_due(cycle):
            self._snapshot.put(self.messages.snapshot(cycle))

    def state_message(self, cycle: Cycle) -> str:
        return self.messages.state(cycle)

    def controller_message(self) -> str:
        return self.messages.controller()

    def _on_event(self, event: Event) -> None:
        self._events.put(self.messages.event(event))

    # -- in (Zenoh threads: parse, validate, queue; the loop does the work) ---------------------------
    def _on_config(self, query: zenoh.Query) -> None:
        """The effective config as YAML (recorders attach it)."""
        query.reply(query.key_expr, self._config_yaml)

    def _on_params(self, query: zenoh.Query) -> None:
        text = query.payload.to_string() if query.payload is not None else ""
        if not text.strip():
            query.reply(query.key_expr, json.dumps({"schema": PARAMS_SCHEMA, "params": params.describe(self.loop.params())}))
            return
        if self.config.zenoh.read_only:
            query.reply_err(error_payload("params are read-only on this daemon (zenoh.read_only)"))
            return
        try:
            future = self.loop.submit_params(json.loads(text))
        except json.JSONDecodeError as exc:
            query.reply_err(error_payload(f"payload is not JSON: {exc.msg} at position {exc.pos}"))
            return
        except params.ParamError as exc:
            query.reply_err(error_payload(str(exc)))
            return
        self._reply_when_done(query, future, lambda value: {"schema": PARAMS_SCHEMA, "params": params.describe(value)})

    def _on_cmd(self, query: zenoh.Query) -> None:
        text = query.payload.to_string() if query.payload is not None else ""
        try:
            request = json.loads(text)
        except json.JSONDecodeError as exc:
            query.reply_err(error_payload(f"payload is not JSON: {exc.msg} at position {exc.pos}"))
            return
        if not isinstance(request, dict) or not isinstance(request.get("action"), str):
            query.reply_err(error_payload('expected {"action": "estop" | "hold" | "resume" | "reset" | "clear_fault"}'))
            return
        if self.config.zenoh.read_only and request["action"] != "estop":
            query.reply_err(error_payload("commands are read-only on this daemon (zenoh.read_only); estop is always accepted"))
            return
        future = self.loop.submit(request["action"])
        self._reply_when_done(query, future, lambda message: {
            "schema": CMD_SCHEMA, "ok": True, "message": message, "state": self.loop.supervisor.state.value})

    @staticmethod
    def _reply_when_done(query: zenoh.Query, future: Future, body) -> None:
        def reply(done: Future) -> None:
            try:
                query.reply(query.key_expr, json.dumps(body(done.result())))
            except Exception as exc:  # rejected by the loop: say why
                query.reply_err(error_payload(str(exc)))
            finally:
                query.drop()  # the reply is final now, not when the garbage collector gets to the query

        future.add_done_callback(reply)

    def close(self) -> None:
        try:
            self.loop.events.listeners.remove(self._on_event)
            self._alive.undeclare()
        finally:
            self.session.close()
