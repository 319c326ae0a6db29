"""Shared fixtures: configs built from the shipped default, so tests exercise what users run."""

from __future__ import annotations

import copy
import socket
import time
from pathlib import Path

import pytest
import yaml

from myod.config import DEFAULT_CONFIG, Config, parse_config

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def default_data() -> dict:
    """The default config file as plain data, to modify per test."""
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


@pytest.fixture
def direct_data(default_data) -> dict:
    """The default config on the in-process ``sim`` backend (no CAN in between): the fast lockstep."""
    default_data["backend"]["name"] = "sim"
    return default_data


def make_config(data: dict, **changes) -> Config:
    """parse_config on a deep copy of ``data`` with dotted-key changes, e.g. ``**{"dep.kappa": 0.1}``."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        *parents, last = dotted.split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = value
    return parse_config(data)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout_s: float = 30.0) -> bool:
    """Wait until something accepts connections on 127.0.0.1:port."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def summary_of(stdout: str) -> dict[str, str]:
    """The key/value lines after "summary:" in myod's output."""
    lines = stdout.split("summary:", 1)[1].strip().splitlines()
    return dict(line.split(None, 1) for line in lines)
