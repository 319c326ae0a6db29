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
import time
from concurrent.futures import Future
from pathlib import Path

import numpy as np
import zenoh

from myod import params
from myod.config import Config, ConfigError, ZenohConfig
from myod.events import Event
from myod.loop import ControlLoop, Cycle

log = logging.getLogger(__name__)

STATE_SCHEMA = "myod.state/1"
CONTROLLER_SCHEMA = "myod.controller/1"
EVENT_SCHEMA = "myod.event/1"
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
            self._params = self.session.declare_queryable(f"{self.prefix}/params", self._on_params)
            self._cmd = self.session.declare_queryable(f"{self.prefix}/cmd", self._on_cmd)
            self._alive = self.session.liveliness().declare_token(f"{self.prefix}/alive")
        except BaseException:
            self.session.close()
            raise
        self._decimation = config.zenoh.state_decimation
        self._controller_every = max(1, round(config.rate_hz / config.zenoh.controller_hz))
        self._seq = 0
        self._muscles = config.muscle_names
        self._connected = loop.connected
        loop.events.listeners.append(self._on_event)
        log.info("zenoh: %s on %s", self.prefix, ", ".join(config.zenoh.listen + config.zenoh.connect))

    # -- out -----------------------------------------------------------------------------------------
    def on_cycle(self, cycle: Cycle) -> None:
        if cycle.index % self._decimation == 0:
            self._state.put(self.state_message(cycle))
        if cycle.index % self._controller_every == 0:
            self._controller.put(self.controller_message())

    def state_message(self, cycle: Cycle) -> str:
        loop, m, wd = self.loop, cycle.measurement, self.loop.watchdog
        self._seq += 1
        y = np.full(len(self._muscles), np.nan)
        if cycle.y is not None:
            y[self._connected] = cycle.y
        # One rounding for all five vectors (numpy's per-call cost dominates at this size).
        x, y, l, s, setpoint = np.round(np.vstack([m.x, y, m.l, m.s, cycle.command.setpoint]), 5).tolist()
        dep = loop.controller
        return json.dumps({
            "schema": STATE_SCHEMA, "robot": self.config.robot, "seq": self._seq, "time": round(m.time, 6),
            "stamp": round(time.time(), 6),
            "state": loop.supervisor.state.value, "reason": loop.supervisor.reason,
            "muscles": self._muscles, "connected": self._connected.tolist(),
            "x": x, "y": [None if v != v else v for v in y], "l": l, "s": s, "setpoint": setpoint,
            "kappa": dep.kappa, "tau": dep.tau, "rate_hz": self.config.rate_hz,
            "overruns": loop.stats.overruns, "invalid_cycles": loop.stats.invalid_cycles,
            "flags": {"valid": m.valid.tolist(), "reflex": wd.reflex.tolist(),
                      "release_blocked": wd.low_tension.tolist(), "over_tension": wd.over_tension.tolist()},
            "reflexes": wd.reflex_count,
        })

    def controller_message(self) -> str:
        dep = self.loop.controller
        C = dep.normalised()
        eig = np.linalg.eigvals(dep.C) if np.all(np.isfinite(dep.C)) else np.array([])
        names = [n for n, c in zip(self._muscles, self._connected) if c]
        return json.dumps({
            "schema": CONTROLLER_SCHEMA, "robot": self.config.robot, "time": round(self.loop.stats.robot_time_s, 6),
            "muscles": names, "C": np.round(C, 5).tolist(),
            "eigenvalues": [[round(float(e.real), 6), round(float(e.imag), 6)] for e in eig],
        })

    def _on_event(self, event: Event) -> None:
        self._events.put(json.dumps({
            "schema": EVENT_SCHEMA, "robot": self.config.robot, "time": round(event.time, 6), "kind": event.kind,
            "message": event.message, "muscle": event.muscle, "board": event.board,
            "level": logging.getLevelName(event.level).lower()}))

    # -- in (Zenoh threads: parse, validate, queue; the loop does the work) ---------------------------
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
