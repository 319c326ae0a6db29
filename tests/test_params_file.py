"""Tuning written back into a config file: values change, comments and layout stay (known texts)."""

from __future__ import annotations

import pytest

from myod.config import load_config
from myod.interfaces.params_file import ParamsFileError, with_params, write_params

CONFIG = """\
# a robot's config
dep:
  kappa: 0.4     # loop gain
  tau: 40        # history
  periodicity:
    enabled: false
sensors:
  alpha: 0.3     # pretension
"""


def test_the_values_change_and_every_comment_stays():
    new = with_params(CONFIG, {"kappa": 0.55, "tau": 100.0})
    assert new == CONFIG.replace("  kappa: 0.4     #", "  kappa: 0.55    #").replace("  tau: 40        #",
                                                                                   "  tau: 100.0     #")


def test_a_missing_key_is_added_to_the_section_and_a_missing_section_made():
    new = with_params(CONFIG, {"bias": 0.1})
    assert "  tau: 40        # history\n" in new and "  bias: 0.1\n" in new
    assert new.index("bias") < new.index("sensors:")
    assert with_params("robot: arm\n", {"kappa": 0.5}) == "robot: arm\ndep:\n  kappa: 0.5\n"


def test_a_nested_key_of_the_same_name_is_not_touched():
    text = "dep:\n  periodicity:\n    kappa: 3\n  kappa: 0.4\n"
    assert with_params(text, {"kappa": 0.2}) == "dep:\n  periodicity:\n    kappa: 3\n  kappa: 0.2\n"


def test_flow_style_is_refused_and_the_file_left_alone(tmp_path):
    path = tmp_path / "flow.yaml"
    path.write_text("dep: {kappa: 0.4}\n")
    with pytest.raises(ParamsFileError, match="flow style"):
        write_params(path, {"kappa": 0.5})
    assert path.read_text() == "dep: {kappa: 0.4}\n"


def test_the_shipped_config_round_trips(tmp_path):
    from myod.config import DEFAULT_CONFIG

    path = tmp_path / "sim.yaml"
    original = DEFAULT_CONFIG.read_text()
    path.write_text(original)
    write_params(path, {"kappa": 0.45, "tau": 100.0})
    config = load_config(path)
    assert (config.dep.kappa, config.dep.tau) == (0.45, 100.0)
    changed = [(a, b) for a, b in zip(original.splitlines(), path.read_text().splitlines()) if a != b]
    assert len(changed) == 2 and all("#" in b for _, b in changed)  # the two lines, comments kept
