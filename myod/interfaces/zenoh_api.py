"""The daemon's Zenoh interface: state, controller and events out; params and cmd in; liveliness.

Key expressions (docs/zenoh-api.md; clients in other languages depend on them), ``<robot>`` from the
config: ``myod/<robot>/state``, ``/controller``, ``/events``, ``/params`` (queryable), ``/cmd``
(queryable), ``/alive`` (liveliness token). Payloads are UTF-8 JSON with a ``schema`` field.

Never in the robot's way: publishers use congestion control DROP (a slow or dead subscriber loses
messages, the loop loses nothing); query callbacks on Zenoh's threads only parse, validate and queue
work for the loop (``ControlLoop.submit``, bounded and coalesced by ``myod.control.requests``), and the reply is
sent when the loop has carried it out. Every query gets an answer: a payload that is too large, not
UTF-8, not JSON, or JSON that Python cannot hold (nested too deeply, integers of thousands of digits)
gets ``reply_err`` with the reason, as does anything unexpected inside a callback.
"""

from __future__ import annotations

import functools
import json
import logging
import re
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import yaml
import zenoh

from myod.control import params
from myod.config import Config, ConfigError, ZenohConfig
from myod.events import Event
from myod.control.loop import ControlLoop
from myod.control.observer import Cycle, Observer
from myod.interfaces.messages import MessageBuilder
from myod.untrusted import UntrustedInput, bounded_text

log = logging.getLogger(__name__)

PARAMS_SCHEMA = "myod.control.params/1"
CMD_SCHEMA = "myod.cmd_reply/1"
NUDGE_SCHEMA = "myod.nudge_reply/1"
ERROR_SCHEMA = "myod.error/1"
MAX_PAYLOAD_BYTES = 64 * 1024  # a params or cmd request is a few dozen bytes


class RequestError(ValueError):
    """A query payload that cannot be a request; the message says why."""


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


def open_session(zc: ZenohConfig) -> zenoh.Session:
    """A Zenoh session for the daemon, or ConfigError naming the key: this runs before the robot is
    armed, so a bad endpoint or a port another process holds stops start-up with exit code 2."""
    try:
        return zenoh.open(session_config(zc))
    except ConfigError:
        raise
    except Exception as exc:  # zenoh.ZError: the endpoint cannot be used
        reason = zenoh_reason(exc)
        hint = _port_in_use_hint(zc) if "in use" in reason else ""
        keys = "zenoh.listen" if zc.listen else "zenoh.connect"
        raise ConfigError(f"{keys}: cannot open the Zenoh session on {zc.listen + zc.connect}: {reason}{hint}") \
            from None


def robots_at(endpoints: list[str], timeout_s: float = 1.0) -> list[str]:
    """The myod robots alive behind these endpoints (their liveliness tokens), asked as a plain client."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(endpoints))
    config.insert_json5("connect/timeout_ms", json.dumps(int(1000 * timeout_s)))
    try:
        with zenoh.open(config) as session:
            replies = session.liveliness().get("myod/*/alive", timeout=timeout_s)
            return sorted({str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None})
    except Exception:  # nothing that speaks Zenoh there
        return []


def _port_in_use_hint(zc: ZenohConfig) -> str:
    robots = robots_at(zc.listen)
    who = (f"another myod (robot {', '.join(repr(r) for r in robots)}) listens there" if robots
           else "another program listens there")
    return f" ({who}: give this daemon another endpoint with --zenoh-listen or zenoh.listen, or run with --no-zenoh)"


def zenoh_reason(exc: BaseException) -> str:
    """zenoh's error text without the Rust source locations it carries."""
    return re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", str(exc)).strip()


def error_payload(message: str) -> str:
    return json.dumps({"schema": ERROR_SCHEMA, "error": message})


def request_json(query: zenoh.Query) -> object | None:
    """The query's payload as JSON (None if empty), or RequestError saying why it cannot be."""
    try:
        text = bounded_text(query.payload.to_bytes() if query.payload is not None else b"", MAX_PAYLOAD_BYTES)
    except UntrustedInput as exc:
        raise RequestError(f"payload: {exc}") from None
    if not text.strip():
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestError(f"payload is not JSON: {exc.msg} at position {exc.pos}") from None
    except RecursionError:
        raise RequestError("payload is nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise RequestError(f"payload cannot be read: {str(exc)[:120]}") from None


DEFERRED = object()  # a callback's return value: the reply comes later, from the loop (it drops the query)


def always_answers(callback):
    """A query callback that cannot leave a query unanswered: anything it raises becomes reply_err, and
    the query is finished (dropped) as soon as its reply is, unless the callback returned DEFERRED."""

    @functools.wraps(callback)
    def guarded(self, query: zenoh.Query) -> None:
        deferred = False
        try:
            deferred = callback(self, query) is DEFERRED
        except RequestError as exc:
            query.reply_err(error_payload(str(exc)))
        except Exception as exc:  # a bug here must not cost the client its answer
            log.exception("zenoh %s: query failed", callback.__name__)
            query.reply_err(error_payload(f"internal error: {type(exc).__name__}: {str(exc)[:200]}"))
        finally:
            if not deferred:
                query.drop()

    return guarded


class ZenohInterface(Observer):
    """The daemon on Zenoh: an observer of the loop (state, controller, events, ground truth, snapshots
    out) and the queryables that take parameters and commands in."""

    def __init__(self, config: Config, loop: ControlLoop, session: zenoh.Session | None = None,
                 messages: MessageBuilder | None = None) -> None:
        """On ``session`` (from ``open_session``; opened here if None), which it closes at ``stop``.
        ``messages``: the builder shared with the recorder (each message built once per cycle)."""
        self.config = config
        self.loop = loop
        self.prefix = f"myod/{config.robot}"
        self._replies = ThreadPoolExecutor(max_workers=1, thread_name_prefix="myod-zenoh-reply")
        self.session = session if session is not None else open_session(config.zenoh)
        try:
            drop = zenoh.CongestionControl.DROP
            self._state = self.session.declare_publisher(f"{self.prefix}/state", congestion_control=drop)
            self._view = self.session.declare_publisher(f"{self.prefix}/view", congestion_control=drop)
            self._controller = self.session.declare_publisher(f"{self.prefix}/controller", congestion_control=drop)
            self._events = self.session.declare_publisher(f"{self.prefix}/events", congestion_control=drop)
            self._truth = self.session.declare_publisher(f"{self.prefix}/ground_truth", congestion_control=drop)
            self._snapshot = self.session.declare_publisher(f"{self.prefix}/snapshot", congestion_control=drop)
            self._config = self.session.declare_queryable(f"{self.prefix}/config", self._on_config)
            self._params = self.session.declare_queryable(f"{self.prefix}/params", self._on_params)
            self._cmd = self.session.declare_queryable(f"{self.prefix}/cmd", self._on_cmd)
            self._nudge = self.session.declare_queryable(f"{self.prefix}/nudge", self._on_nudge)
            self._alive = self.session.liveliness().declare_token(f"{self.prefix}/alive")
        except BaseException:
            self.session.close()
            raise
        self._decimation = config.zenoh.state_decimation
        self._view_every = max(1, round(config.rate_hz / config.zenoh.view_hz))
        self.messages = messages or MessageBuilder(loop)
        self._has_truth = loop.backend.ground_truth() is not None
        self._config_yaml = yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
        log.info("zenoh: %s on %s", self.prefix, ", ".join(config.zenoh.listen + config.zenoh.connect))

    # -- out -----------------------------------------------------------------------------------------
    def on_cycle(self, cycle: Cycle) -> None:
        if cycle.index % self._decimation == 0:
            self._state.put(self.messages.state(cycle))
            truth = self.messages.ground_truth(cycle) if self._has_truth else None
            if truth is not None:
                self._truth.put(truth)
        if cycle.index % self._view_every == 0:
            self._view.put(self.messages.state(cycle))  # the same message, at a rate for eyes
        if self.messages.controller_due(cycle):
            self._controller.put(self.messages.controller(cycle))
        if self.messages.snapshot_due(cycle):
            self._snapshot.put(self.messages.snapshot(cycle))

    def on_event(self, event: Event) -> None:
        self._events.put(self.messages.event(event))

    # -- in (Zenoh threads: parse, validate, queue; the loop does the work) ---------------------------
    @always_answers
    def _on_config(self, query: zenoh.Query) -> None:
        """The effective config as YAML (recorders attach it)."""
        query.reply(query.key_expr, self._config_yaml)

    @always_answers
    def _on_params(self, query: zenoh.Query) -> None:
        request = request_json(query)
        if request is None:
            query.reply(query.key_expr, json.dumps({"schema": PARAMS_SCHEMA, "params": params.describe(self.loop.params())}))
            return
        if self.config.zenoh.read_only:
            query.reply_err(error_payload("params are read-only on this daemon (zenoh.read_only)"))
            return
        try:
            future = self.loop.submit_params(request)
        except params.ParamError as exc:
            query.reply_err(error_payload(str(exc)))
            return
        return self._reply_when_done(query, future,
                                     lambda value: {"schema": PARAMS_SCHEMA, "params": params.describe(value)})

    @always_answers
    def _on_cmd(self, query: zenoh.Query) -> None:
        request = request_json(query)
        if not isinstance(request, dict) or not isinstance(request.get("action"), str):
            query.reply_err(error_payload('expected {"action": "estop" | "hold" | "resume" | "reset" | "clear_fault" '
                                          '| "jog", ...}'))
            return
        if self.config.zenoh.read_only and request["action"] != "estop":
            query.reply_err(error_payload("commands are read-only on this daemon (zenoh.read_only); estop is always accepted"))
            return
        if request["action"] == "jog":  # {"action": "jog", "muscle": NAME, "to": L}: while PAUSED
            future = self.loop.submit_jog(request.get("muscle"), request.get("to"))
        else:
            future = self.loop.submit(request["action"])
        return self._reply_when_done(query, future, lambda message: {
            "schema": CMD_SCHEMA, "ok": True, "message": message, "state": self.loop.supervisor.state.value})

    @always_answers
    def _on_nudge(self, query: zenoh.Query) -> None:
        """A signal superimposed on y while RUNNING (``myod.control.nudge``), renewed by the client within its
        lease; refused on a read-only daemon."""
        request = request_json(query)
        if self.config.zenoh.read_only:
            query.reply_err(error_payload("nudge is refused on this daemon (zenoh.read_only)"))
            return
        future = self.loop.submit_nudge(request)
        return self._reply_when_done(query, future, lambda message: {
            "schema": NUDGE_SCHEMA, "ok": True, "message": message, "state": self.loop.supervisor.state.value})

    def _reply_when_done(self, query: zenoh.Query, future: Future, body) -> object:
        """Answer when the loop has carried the request out. The answer is sent from a thread of its own:
        the loop only resolves the future, so a burst of replies never lengthens a cycle."""
        def reply(done: Future) -> None:
            try:
                query.reply(query.key_expr, json.dumps(body(done.result())))
            except Exception as exc:  # rejected by the loop (or busy): say why
                query.reply_err(error_payload(str(exc)))
            finally:
                query.drop()  # the reply is final now, not when the garbage collector gets to the query

        def send_later(done: Future) -> None:
            try:
                self._replies.submit(reply, done)
            except RuntimeError:  # closing: no reply thread any more
                reply(done)

        future.add_done_callback(send_later)
        return DEFERRED

    def stop(self) -> None:
        try:
            self._alive.undeclare()
            self._replies.shutdown(wait=True)  # the answers already decided still go out
        finally:
            self.session.close()
