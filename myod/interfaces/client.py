"""A small client for myod daemons over Zenoh: find robots, watch their state, tune, command.

    with MyodClient("tcp/127.0.0.1:7447") as client:
        print(client.robots())
        client.set_params("arm", kappa=0.5)
        client.subscribe_state("arm", lambda state: print(state["kappa"], state["state"]))

Callbacks run on Zenoh's threads: keep them short (hand data to your own thread or queue).
"""

from __future__ import annotations

import json
from typing import Callable

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class MyodError(RuntimeError):
    """The daemon refused (the message says why) or did not answer."""


def client_config(connect: str | list[str] = DEFAULT_ENDPOINT, config_file: str | None = None) -> zenoh.Config:
    """A peer that listens nowhere and connects to the given endpoint(s), retrying in the background:
    opening succeeds with no daemon up, and a daemon that restarts is found again."""
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    endpoints = [connect] if isinstance(connect, str) else list(connect)
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(endpoints))
    return config


class MyodClient:
    def __init__(self, connect: str | list[str] = DEFAULT_ENDPOINT, *, config_file: str | None = None,
                 timeout_s: float = 2.0) -> None:
        self.timeout_s = timeout_s
        self.connect = connect if isinstance(connect, str) else ", ".join(connect)
        self.session = zenoh.open(client_config(connect, config_file))
        self._subscriptions: list = []

    def __enter__(self) -> "MyodClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    # -- discovery -----------------------------------------------------------------------------------
    def robots(self) -> list[str]:
        """Names of the robots whose daemons are alive now."""
        replies = self.session.liveliness().get("myod/*/alive", timeout=self.timeout_s)
        return sorted(str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None)

    def watch_robots(self, callback: Callable[[str, bool], None]):
        """callback(robot, alive) whenever a daemon appears or goes (current ones reported first)."""
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr).split("/")[1], sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber("myod/*/alive", on_sample, history=True)
        self._subscriptions.append(sub)
        return sub

    # -- streams -------------------------------------------------------------------------------------
    def subscribe(self, robot: str, topic: str, callback: Callable[[dict], None]):
        """topic: state, controller or events; callback gets the decoded JSON message."""
        def on_sample(sample: zenoh.Sample) -> None:
            callback(json.loads(sample.payload.to_string()))

        sub = self.session.declare_subscriber(f"myod/{robot}/{topic}", on_sample)
        self._subscriptions.append(sub)
        return sub

    def subscribe_state(self, robot: str, callback: Callable[[dict], None]):
        return self.subscribe(robot, "state", callback)

    # -- requests ------------------------------------------------------------------------------------
    def _get(self, key: str, payload: str | None) -> dict:
        for reply in self.session.get(key, payload=payload, timeout=self.timeout_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
            text = reply.err.payload.to_string()
            try:
                message = json.loads(text).get("error", text)
            except (json.JSONDecodeError, AttributeError):
                message = text
            raise MyodError(message)
        raise MyodError(self._no_answer(key))

    def _no_answer(self, key: str) -> str:
        robot = key.split("/")[1]
        return (f"no answer from {key} within {self.timeout_s:g} s: is the daemon running (myod run), as robot "
                f"{robot} (--robot), on {self.connect} (--connect)?")

    def config_yaml(self, robot: str) -> str:
        """The daemon's effective config, as YAML."""
        for reply in self.session.get(f"myod/{robot}/config", timeout=self.timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_string()
        raise MyodError(self._no_answer(f"myod/{robot}/config"))

    def params(self, robot: str) -> dict:
        """All tunable parameters: {name: {value, min, max, unit, description}}."""
        return self._get(f"myod/{robot}/params", None)["params"]

    def set_params(self, robot: str, **values: float) -> dict:
        """Apply all values together from the next cycle, or none (MyodError says which and why)."""
        return self._get(f"myod/{robot}/params", json.dumps(values))["params"]

    def nudge(self, robot: str, y: list[float] | dict[str, float] | None = None, *, lease_s: float = 0.5,
              pattern: list[list[float] | dict[str, float]] | None = None, dt_s: float = 0.02) -> dict:
        """Superimpose ``y`` (a value per connected muscle, or {muscle: value}) on the controller's output for
        ``lease_s``, or a ``pattern`` of rows ``dt_s`` apart (each row like ``y``); send again within the
        lease to keep it. Clipped to the daemon's nudge_max, at most nudge_rate per second; MyodError if
        refused (not RUNNING, read-only, a bad request)."""
        request = {"lease_s": lease_s, **({"y": y} if pattern is None else {"pattern": {"dt": dt_s, "y": pattern}})}
        return self._get(f"myod/{robot}/nudge", json.dumps(request))

    def command(self, robot: str, action: str) -> dict:
        """estop, hold, resume, reset or clear_fault; MyodError if refused."""
        return self._get(f"myod/{robot}/cmd", json.dumps({"action": action}))

    def jog(self, robot: str, muscle: str, to: float) -> dict:
        """While PAUSED: move one muscle's set point to ``to`` (l), through the watchdog; MyodError if refused."""
        return self._get(f"myod/{robot}/cmd", json.dumps({"action": "jog", "muscle": muscle, "to": to}))
