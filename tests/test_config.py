"""A bad config stops start-up with a message naming the key, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from conftest import REPO, deep_merge, make_config
from myod.cli import main
from myod.config import ConfigError, load_config
from myod.yaml_safe import load_yaml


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
    ({"dep.kappa": 0}, "dep.kappa: Input should be greater than or equal to 0.001"),
    ({"dep.kappa": -1.5}, "dep.kappa: Input should be greater than or equal to 0.001"),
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
    assert "dep.kappa: Input should be greater than or equal to 0.001 (got 0)" in err and "Traceback" not in err


def test_cli_reports_unreadable_and_invalid_yaml(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
    assert main(["run", "--config", write(tmp_path, "dep: [unclosed\n")]) == 2
    assert "not valid YAML" in capsys.readouterr().err


@pytest.mark.realtime
def test_installed_command_exits_2_without_traceback(tmp_path, default_data):
    default_data["surprise"] = 1
    proc = subprocess.run([sys.executable, "-m", "myod.cli", "run", "--config", write(tmp_path, default_data)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "surprise: unknown key" in proc.stderr and "Traceback" not in proc.stderr


# -- hostile values: every one of these once validated and then ran silently, crashed or hung ----------------------
def default_text() -> str:
    from myod.config import DEFAULT_CONFIG

    return DEFAULT_CONFIG.read_text()


HOSTILE = [
    ("backend:\n  name: sim-can\n  options: {stale_after_cycles: 1000000000}\n", "backend.options.stale_after_cycles"),
    ("backend:\n  options: {stale_after_cycles: 20}\n", "200 ms at rate_hz 100, longer than host_timeout_ms 100"),
    ("safety: {enabled: 'off'}\n", "safety.enabled: Input should be a valid boolean (got 'off')"),
    ("safety: {slack_debounce_s: 1.0e9}\n", "safety.slack_debounce_s: Input should be less than or equal to 1"),
    ("safety: {slack_fault_s: 1.0e9}\n", "safety.slack_fault_s: Input should be less than or equal to 30"),
    ("safety: {over_tension_level: -1}\n", "safety.over_tension_level: Input should be greater than 0"),
    ("safety: {over_tension_level: .nan}\n", "safety.over_tension_level: Input should be a finite number"),
    ("safety: {over_tension_level: 0.8}\n", "safety.over_tension_level: 0.8 can never be reached"),
    ("safety: {over_tension_s: 0.6}\n", "safety.over_tension_s: renamed to safety.over_tension_level (a level of s, not "
     "seconds)"),
    ("safety: {hold_ramp_s: .inf}\n", "safety.hold_ramp_s: Input should be a finite number"),
    ("safety: {hold_ramp_s: 1.0e9}\n", "safety.hold_ramp_s: Input should be less than or equal to 5"),
    ("safety: {slack_muscles_fault: 12}\n", "safety.slack_muscles_fault: 12 is more than the 11 connected"),
    ("safety: {invalid_cycles_fault: 1000}\n", "safety.invalid_cycles_fault: 1000 cycles is more than one second"),
    ("dep: {kappa: true}\n", "dep.kappa: Input should be a valid number (got True)"),
    ("dep: {kappa: '0.4'}\n", "dep.kappa: Input should be a valid number (got '0.4')"),
    ("dep: {kappa: 20}\n", "dep.kappa: Input should be less than or equal to 10"),
    ("dep: {soft_start_s: .inf}\n", "dep.soft_start_s: Input should be a finite number"),
    ("dep: {theta: 2.0}\n", "dep.theta: Input should be a valid integer"),
    ("seed: -1\n", "seed: Input should be greater than or equal to 0"),
    ("rate_hz: 1.0e-6\n", "rate_hz: Input should be greater than or equal to 10"),
    ("backend:\n  name: sim-can\n  options: {motor_half_range_m: 1.0e6}\n", "backend.options.motor_half_range_m"),
    ("zenoh: {listen: ['tcp/127.0.0.1:99999']}\n", "zenoh.listen: 'tcp/127.0.0.1:99999': expected HOST:PORT"),
    ("zenoh: {listen: [nonsense]}\n", "zenoh.listen: 'nonsense': expected PROTOCOL/ADDRESS"),
    ("zenoh: {config_file: /nonexistent/zenoh.json5}\n", "zenoh.config_file: no such file"),
    ("zenoh: {read_only: 'yes'}\n", "zenoh.read_only: Input should be a valid boolean"),
    ("dep:\n  kappa: 0.4\n  kappa: 5\n", "duplicate key 'kappa'"),
]


@pytest.mark.parametrize("extra, expected", HOSTILE, ids=[e for e, _ in HOSTILE])
def test_check_config_refuses_hostile_values_naming_the_key(tmp_path, capsys, extra, expected):
    path = tmp_path / "bad.yaml"
    if "kappa: 5" in extra:  # the duplicate key, as raw text: safe_load would hide it
        path.write_text(default_text().replace("  kappa: 0.4", "  kappa: 0.4\n  kappa: 5", 1))
    else:
        path.write_text(yaml.safe_dump(deep_merge(yaml.safe_load(default_text()), load_yaml(extra))))
    assert main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert "Traceback" not in err


def test_exponents_without_a_dot_are_numbers():
    """YAML 1.1 (PyYAML) reads 1e-3 as a string; a user means a number."""
    assert load_yaml("a: 1e-3\nb: 1e9\nc: -2.5E+2\nd: '1e3'\n") == {"a": 1e-3, "b": 1e9, "c": -250.0, "d": "1e3"}


def test_files_that_are_not_configs(tmp_path, capsys):
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"robot: arm\n\xff\xfe\x00garbage")
    assert main(["check-config", str(binary)]) == 2
    assert "not UTF-8 text" in capsys.readouterr().err


def test_an_alias_bomb_is_refused_quickly_with_a_short_message(tmp_path):
    """1 KB of YAML that expands to 9**9 values: once 13 s, 1.5 GB and a 522 MB error message."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    proc = subprocess.run([sys.executable, "-m", "myod.cli", "check-config", str(bomb)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert "aliases expand to more than" in proc.stderr and len(proc.stderr) < 2000


def test_a_huge_value_is_not_repeated_in_the_error(tmp_path, capsys):
    data = yaml.safe_load(default_text())
    data["robot"] = "x" * 1_000_000
    path = tmp_path / "huge.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "robot:" in err and len(err) < 1000


def test_anchors_and_merge_keys_still_work(tmp_path, capsys):
    """sim-tcp.yaml uses anchors; a merge key may override what it merged (that is not a duplicate)."""
    assert main(["check-config", str(REPO / "configs" / "sim-tcp.yaml")]) == 0
    text = default_text().replace("dep:\n", "x-dep: &dep {kappa: 0.3, tau: 40}\ndep:\n  <<: *dep\n", 1)
    text = text.replace("  tau: 40 ", "  tau: 50 ", 1)
    path = tmp_path / "merged.yaml"
    path.write_text(text)
    assert main(["check-config", str(path)]) == 0, capsys.readouterr().err
    assert load_config(path).dep.tau == 50


def test_safety_off_on_hardware_is_said_loudly(tmp_path):
    config = yaml.safe_load((REPO / "configs" / "sim-tcp.yaml").read_text())
    config["safety"] = {"enabled": False}
    path = tmp_path / "unsafe.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = subprocess.run([sys.executable, "-m", "myod.cli", "check-config", str(path)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0
    assert "WARNING" in proc.stderr and "safety.enabled: false" in proc.stderr and "DRIVES HARDWARE" in proc.stderr


def write_yaml(path, data) -> str:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


GOOD = {"length_min_m": -0.01, "length_max_m": 0.012, "spring_max_m": 0.05}


def test_a_calibration_file_calibrates_the_muscles_it_names(tmp_path, default_data):
    (tmp_path / "cal").mkdir()
    write_yaml(tmp_path / "cal" / "arm.cal.yaml", {"muscles": {"biceps": GOOD}})
    config = load_config(write_yaml(tmp_path / "arm.yaml", {**default_data, "calibration_file": "cal/arm.cal.yaml"}))
    by_name = {m.name: m for m in config.muscles}
    assert by_name["biceps"].calibration.length_max_m == 0.012  # relative to the config's folder
    assert by_name["triceps"].calibration is None


def test_the_calibration_file_wins_over_an_inline_first_guess_and_says_so(tmp_path, default_data, caplog):
    """The shipped robot configs carry first guesses inline; after myod calibrate, setting calibration_file
    (in the file, or --set calibration_file=...) is all it takes: the measured entry is used, and logged."""
    import logging

    write_yaml(tmp_path / "arm.cal.yaml", {"muscles": {"biceps": GOOD}})
    data = {**default_data, "calibration_file": "arm.cal.yaml"}
    data["muscles"][8]["calibration"] = {**GOOD, "length_max_m": 0.011}
    with caplog.at_level(logging.INFO, logger="myod.config"):
        config = load_config(write_yaml(tmp_path / "arm.yaml", data))
    assert config.muscles[8].calibration.length_max_m == GOOD["length_max_m"]
    assert "overrides the inline calibration of biceps" in caplog.text


@pytest.mark.parametrize("calibration, inline, expected", [
    ({"muscles": {"bicep": GOOD}}, False, "calibrates 'bicep', which is not a muscle of this config"),
    ({"muscles": {"biceps": {**GOOD, "length_max_m": -0.02}}}, False,
     "arm.cal.yaml: muscles.biceps: length_min_m must be smaller than length_max_m"),
    ({"muscles": {"biceps": {**GOOD, "spring_max_m": "0.05"}}}, False, "arm.cal.yaml: muscles.biceps.spring_max_m"),
    ({"muscle": {}}, False, "arm.cal.yaml: muscle: unknown key"),
    (None, False, "arm.cal.yaml: cannot read calibration file"),
], ids=["unknown-muscle", "inverted", "string-number", "unknown-key", "missing"])
def test_a_bad_calibration_file_is_refused_naming_file_and_key(tmp_path, default_data, capsys, calibration, inline,
                                                              expected):
    if calibration is not None:
        write_yaml(tmp_path / "arm.cal.yaml", calibration)
    data = {**default_data, "calibration_file": "arm.cal.yaml"}
    if inline:
        data["muscles"][8]["calibration"] = GOOD
    assert main(["check-config", write_yaml(tmp_path / "arm.yaml", data)]) == 2
    assert expected in capsys.readouterr().err


def test_calibrate_may_start_before_its_file_exists(tmp_path, default_data):
    path = write_yaml(tmp_path / "arm.yaml", {**default_data, "calibration_file": "arm.cal.yaml"})
    with pytest.raises(ConfigError, match="cannot read calibration file"):
        load_config(path)
    assert load_config(path, calibration_may_be_missing=True).calibration_file == "arm.cal.yaml"


def test_check_config_lists_every_error_at_once_and_suggests_the_nearest_key(tmp_path, capsys, default_data):
    """Misspelt keys at three depths, a bound broken and a bad backend option: all reported in one go (the
    backend's options no longer wait for the rest to be fixed), each misspelling with the key it meant."""
    data = deep_merge(default_data, {"dep": {"kapa": 0.4}, "safety": {"slack_fault_s": 100},
                                     "backend": {"options": {"motor_half_rnage_m": 0.012, "speed_limit_m_s": -1}}})
    data["muscles"][0]["conected"] = False
    path = tmp_path / "typos.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err
    for line in ("dep.kapa: unknown key (did you mean 'kappa'?)",
                 "safety.slack_fault_s: Input should be less than or equal to 30 (got 100)",
                 "muscles[0].conected: unknown key (did you mean 'connected'?)",
                 "backend.options.speed_limit_m_s: Input should be greater than 0 (got -1)",
                 "backend.options.motor_half_rnage_m: unknown key (did you mean 'motor_half_range_m'?)"):
        assert line in err, err
    path.write_text(yaml.safe_dump(deep_merge(default_data, {"dep": {"zzz": 1}})))
    assert main(["check-config", str(path)]) == 2
    assert "dep.zzz: unknown key\n" in capsys.readouterr().err  # nothing near: no guess


def test_a_wrong_flag_gets_the_commands_own_usage(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--lockstp"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: myod run ") and "myod run: error: unrecognized arguments: --lockstp" in err


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "configs").glob("*.yaml")))
def test_every_shipped_config_is_valid(name):
    load_config(REPO / "configs" / name)


@pytest.mark.parametrize("name, profile", [("motorboard-robot.yaml", "motor-board"), ("robot.yaml", "myod")])
def test_the_robot_configs_drive_socketcan_can0_and_no_simulator(name, profile):
    """What tools/install-service installs for a robot (its default: motorboard-robot.yaml) talks to
    real boards on can0; the simulator's config is the --simulator case, apart."""
    config = load_config(REPO / "configs" / name)
    options = config.backend_options()
    assert config.backend.name == "can" and options.interface == "socketcan" and options.channel == "can0"
    assert options.profile == profile
    script = (REPO / "tools" / "install-service").read_text()
    assert 'config="$repo/configs/motorboard-robot.yaml"' in script
    assert '--simulator) simulator=1; config="$repo/configs/sim-tcp.yaml"' in script


def test_listening_beyond_this_machine_without_authentication_is_warned_about(default_data):
    from myod.config import config_warnings

    assert config_warnings(make_config(default_data)) == []  # the control: loopback only
    warnings = config_warnings(make_config(default_data, **{"zenoh.listen": ["tcp/0.0.0.0:7447"],
                                                            "foxglove.enabled": True, "foxglove.host": "0.0.0.0"}))
    assert any(w.startswith("zenoh.listen: tcp/0.0.0.0:7447") and "command the robot" in w for w in warnings)
    assert any(w.startswith("foxglove.host: 0.0.0.0") for w in warnings)
    quiet = make_config(default_data, **{"zenoh.listen": ["tcp/[::1]:7447", "tcp/localhost:7448"]})
    assert config_warnings(quiet) == []


def test_the_reflex_reach_is_bounded_by_the_calibrated_range(default_data):
    with pytest.raises(ConfigError, match=r"safety.reflex_reach: .*less than or equal to 2"):
        make_config(default_data, **{"safety.reflex_reach": 10})
    make_config(default_data, **{"safety.reflex_reach": 2})
