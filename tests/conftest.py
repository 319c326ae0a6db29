"""Shared fixtures: configs built from the shipped default, so tests exercise what users run."""

from __future__ import annotations

import copy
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
