"""One table of tunables (myod.control.params.BOUNDS): the config, a resumed snapshot, the live validation and
the TUI's keys all stop at the same limits, with the same words."""

from __future__ import annotations

import pytest

from conftest import make_config
from myod.control import params
from myod.registry import create_backend
from myod.config import ConfigError
from myod.control.loop import ControlLoop


@pytest.mark.parametrize("name", sorted(params.BOUNDS))
def test_the_config_takes_its_bounds_from_the_table(name, default_data):
    from myod.config import Config

    bound, key = params.BOUNDS[name], params.CONFIG_KEYS[name]
    section, field_name = key.split(".")
    field = Config.model_fields[section].annotation.model_fields[field_name]
    limits = {type(m).__name__: getattr(m, type(m).__name__.lower(), None) for m in field.metadata}
    assert (limits["Ge"], limits["Le"]) == (bound.low, bound.high)
    make_config(default_data, **{key: bound.high})  # the limit itself is fine
    with pytest.raises(ConfigError, match=f"{key}: Input should be less than or equal to {bound.high:g}"):
        make_config(default_data, **{key: bound.high * 2 if bound.high > 0 else 2.0})


def test_a_snapshot_beyond_the_table_is_refused_and_changes_nothing(direct_data):
    """The old failure: a config with kappa 20 ran, then its own snapshot could not be resumed. Now the
    config stops at 10 too; a snapshot edited beyond the table is refused naming the limit."""
    config = make_config(direct_data)
    loop = ControlLoop(config, create_backend(config))
    try:
        loop.run(duration_s=0.2, lockstep=True)
        snapshot = loop.snapshot(loop.step())
        snapshot["params"]["kappa"] = 20.0
        fresh = ControlLoop(config, create_backend(config))
        with pytest.raises(params.ParamError, match=r"kappa: 20 is outside \[0.001, 10\]"):
            fresh.restore(snapshot)
        assert fresh.controller.kappa == 0.4
        fresh.backend.close()
    finally:
        loop.backend.close()


def test_a_tui_step_beyond_the_table_is_refused_without_sending():
    from myod.interfaces.tui.app import MyodTui

    app = MyodTui(connect="tcp/127.0.0.1:9")  # never mounted: nothing may be sent
    app.robot, app.state = "arm", {"kappa": 9.95, "tau": 1.0}
    app.action_nudge("kappa", 1, 1)  # ]: one coarse step, to 10.05
    assert "kappa = 10.05 refused: kappa: 10.05 is outside [0.001, 10]" in app.message
    app.action_nudge("tau", -1, 0)  # t below its lower limit of 1 step
    assert "tau = 0 refused: tau: 0 is outside [1, 100000]" in app.message


def test_steps_and_the_recommended_range_come_from_the_table():
    assert params.stepped("kappa", 0.4, 1) == 0.41 and params.stepped("kappa", 0.4, -1, coarse=True) == 0.3
    assert params.stepped("tau", 40, 1, coarse=True) == 50
    assert params.outside_recommended("kappa", 0.4) is None
    assert params.outside_recommended("kappa", 7.0) == "kappa 7 is outside the recommended 0.1 .. 1"
    assert params.outside_recommended("tau", 5000.0) is None  # no recommendation for tau
    described = params.describe({"kappa": 0.4, "tau": 40.0, "bias": 0.0, "r": 1e-3, "nudge_max": 0.3, "nudge_rate": 2.0})
    assert described["kappa"]["step"] == 0.01 and described["kappa"]["recommended"] == [0.1, 1.0]


@pytest.mark.parametrize("value, why", [("0.5", "must be a number, got str '0.5'"), (True, "must be a number, got bool"),
                                        (None, "must be a number, got NoneType"), ([0.5], "must be a number, got list")])
def test_a_value_that_is_not_a_number_is_refused_with_its_type(value, why):
    """JSON from a remote client: a string that looks like a number, or true (which Python counts as 1),
    is refused, not converted."""
    from myod.control.params import ParamError, validate

    with pytest.raises(ParamError, match=f"kappa: {why}"):
        validate({"kappa": value})
    assert validate({"kappa": 0.5}) == {"kappa": 0.5}
