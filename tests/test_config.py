"""A bad config stops start-up with a message naming the key, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from conftest import make_config
from myod.cli import main
from myod.config import ConfigError, load_config


def test_default_config_loads():
    config = load_config()
    assert config.backend.name == "sim-can" and config.rate_hz == 100
    assert len(config.muscles) == 11 and all(m.connected for m in config.muscles)


def write(tmp_path, data) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return str(path)


@pytest.mark.parametrize("change, expected", [
    ({"dep.kapa": 1.0}, "dep.kapa: unknown key"),
    ({"rate_hz": "fast"}, "rate_hz: Input should be a valid number"),
    ({"dep.kappa": 0}, "dep.kappa: Input should be greater than 0"),
    ({"dep.kappa": -1.5}, "dep.kappa: Input should be greater than 0"),
    ({"dep.tau": 0.5}, "dep.tau"),
    ({"dep.periodicity.period_steps": 7}, "dep.periodicity.period_steps: must be even"),
    ({"sensors.alpha": 1.5}, "sensors.alpha"),
    ({"backend.name": "nonsense"}, "backend.name: unknown backend 'nonsense'"),
    ({"backend.options.speed_limit": 1}, "backend.options.speed_limit: unknown key"),
    ({"backend.options.speed_limit_m_s": -1}, "backend.options.speed_limit_m_s: Input should be greater than 0"),
])
def test_bad_values_name_the_key(default_data, change, expected):
    with pytest.raises(ConfigError) as info:
        make_config(default_data, **change)
    assert expected in str(info.value)


def test_missing_muscle_is_named(default_data):
    default_data["muscles"] = [m for m in default_data["muscles"] if m["name"] != "triceps"]
    with pytest.raises(ConfigError, match="muscles: missing muscle 'triceps'"):
        make_config(default_data)


def test_muscle_without_name_names_its_index(default_data):
    del default_data["muscles"][3]["name"]
    with pytest.raises(ConfigError, match=r"muscles\[3\]\.name: Field required"):
        make_config(default_data)


def test_duplicate_ids_and_inverted_calibration(default_data):
    default_data["muscles"][1]["id"] = 0
    with pytest.raises(ConfigError, match="duplicate id 0"):
        make_config(default_data)
    default_data["muscles"][1]["id"] = 1
    default_data["muscles"][2]["calibration"] = {"length_min_m": 0.2, "length_max_m": 0.1, "spring_max_m": 0.05}
    with pytest.raises(ConfigError, match=r"muscles\[2\]\.calibration: length_min_m must be smaller"):
        make_config(default_data)


def test_all_errors_reported_at_once(default_data):
    with pytest.raises(ConfigError) as info:
        make_config(default_data, **{"dep.kappa": -1, "rate_hz": 0})
    assert "dep.kappa" in str(info.value) and "rate_hz" in str(info.value)


def test_cli_exits_2_naming_the_key(tmp_path, default_data, capsys):
    default_data["dep"]["kappa"] = 0
    assert main(["run", "--config", write(tmp_path, default_data), "--duration", "1", "--lockstep"]) == 2
    err = capsys.readouterr().err
    assert "dep.kappa: Input should be greater than 0 (got 0)" in err and "Traceback" not in err


def test_cli_reports_unreadable_and_invalid_yaml(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
    assert main(["run", "--config", write(tmp_path, "dep: [unclosed\n")]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_installed_command_exits_2_without_traceback(tmp_path, default_data):
    default_data["surprise"] = 1
    proc = subprocess.run([sys.executable, "-m", "myod.cli", "run", "--config", write(tmp_path, default_data)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "surprise: unknown key" in proc.stderr and "Traceback" not in proc.stderr
