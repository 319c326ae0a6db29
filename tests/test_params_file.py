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
                                                                                   "  tau: 100       #")


def test_only_what_was_tuned_is_rewritten_and_in_the_files_own_notation():
    """The TUI's w and myod params save send every parameter: the ones nobody touched stay as written
    (1.0e-3 stays 1.0e-3, not 0.001), an integer tau stays an integer."""
    text = "dep:\n  r: 1.0e-3   # learning rate\n  tau: 40\n  kappa: 0.4\n"
    assert with_params(text, {"r": 0.001, "tau": 40.0, "kappa": 0.5}) == \
        "dep:\n  r: 1.0e-3   # learning rate\n  tau: 40\n  kappa: 0.5\n"
    assert with_params(text, {"tau": 60.0}) == text.replace("tau: 40", "tau: 60")
    assert with_params(text, {"r": 0.002}) == text.replace("r: 1.0e-3   #", "r: 0.002    #")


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


# -- written safely: hostile and unlucky files (each of these failed before: a traceback, a temp file left,
# -- the link replaced, another file overwritten, a mode widened, an edit lost) ------------------------------
def _no_temporaries(directory) -> bool:
    return not [p for p in directory.iterdir() if p.name.endswith(".tmp")]


def test_a_symlinked_config_updates_its_target_and_stays_a_link(tmp_path):
    real = tmp_path / "real" / "robot.yaml"
    real.parent.mkdir()
    real.write_text(CONFIG)
    link = tmp_path / "robot.yaml"
    link.symlink_to(real)
    write_params(link, {"kappa": 0.5})
    assert link.is_symlink() and "kappa: 0.5" in real.read_text() and _no_temporaries(real.parent)


def test_a_planted_temporary_symlink_is_never_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    path = tmp_path / "robot.yaml"
    path.write_text(CONFIG)
    (tmp_path / ".robot.yaml.tmp").symlink_to(victim)  # the name the old code wrote through
    write_params(path, {"kappa": 0.5})
    assert victim.read_text() == "precious\n" and "kappa: 0.5" in path.read_text()


def test_the_mode_is_kept_and_a_read_only_file_refused(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text(CONFIG)
    path.chmod(0o640)
    write_params(path, {"kappa": 0.5})
    assert path.stat().st_mode & 0o777 == 0o640
    path.chmod(0o444)
    with pytest.raises(ParamsFileError, match=r"read-only \(mode 0444\)"):
        write_params(path, {"kappa": 0.6})
    assert "kappa: 0.5" in path.read_text() and path.stat().st_mode & 0o777 == 0o444


def test_an_edit_made_since_it_was_read_is_not_overwritten(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text(CONFIG)
    read = path.read_text()
    path.write_text(CONFIG.replace("tau: 40", "tau: 55"))  # the operator's editor, meanwhile
    with pytest.raises(ParamsFileError, match="changed on disk since it was read"):
        write_params(path, {"kappa": 0.5}, read_before=read)
    assert "tau: 55" in path.read_text() and "kappa: 0.4" in path.read_text()


@pytest.mark.parametrize("text, message", [
    ('"dep":\n  kappa: 0.4\n', "cannot be edited safely"),  # a quoted key
    ("dep:\n  kappa: 0.4\n---\nrobot: arm\n", "cannot be edited safely"),  # two documents
])
def test_files_it_cannot_edit_are_refused_in_one_line(tmp_path, text, message):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    with pytest.raises(ParamsFileError, match=message) as info:
        write_params(path, {"kappa": 0.5})
    assert "\n" not in str(info.value) and path.read_text() == text and _no_temporaries(tmp_path)


def test_a_directory_that_refuses_the_temporary_file_leaves_everything_as_it_was(tmp_path):
    """Full disk, immutable or read-only directory: the write fails, one line, nothing left behind. A
    read-only directory stands in for them (root ignores it, so the test simulates ENOSPC then)."""
    import errno
    import os
    from unittest import mock

    path = tmp_path / "robot.yaml"
    path.write_text(CONFIG)
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with mock.patch("myod.interfaces.params_file.os.fsync", full):
        with pytest.raises(ParamsFileError, match="No space left on device"):
            write_params(path, {"kappa": 0.5})
    assert path.read_text() == CONFIG and _no_temporaries(tmp_path)
    assert real_fsync is os.fsync


def test_the_bounds_of_a_superimposed_signal_are_not_written_into_dep(tmp_path):
    """The daemon reports nudge_max and nudge_rate with DEP's parameters; they start from the config's nudge:
    section and are not DEP's: myod params save and the TUI's w leave them out."""
    path = tmp_path / "arm.yaml"
    path.write_text(CONFIG)
    new = write_params(path, {"kappa": 0.5, "tau": 40.0, "nudge_max": 0.2, "nudge_rate": 3.0})
    assert new == CONFIG.replace("  kappa: 0.4     #", "  kappa: 0.5     #") and "nudge" not in new
