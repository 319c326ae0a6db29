"""The package as a user installs it: a wheel in a fresh venv, run from a directory that is not a
checkout, finds its default config, its DBC files and its scenarios."""

from __future__ import annotations

import subprocess
import sys
import sysconfig

import pytest

from conftest import REPO, summary_of


@pytest.mark.slow
def test_the_wheel_installs_into_a_fresh_venv_and_runs_from_any_directory(tmp_path):
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    wheel = next(wheels.glob("myod-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    # The dependencies are this environment's (no network needed); myod itself only from the wheel. A
    # .pth line adds a directory without reading its own .pth files, so a checkout's editable install
    # there stays invisible.
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    paths = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (venv / "lib").joinpath(site.split("/lib/", 1)[1], "zz-deps.pth").write_text("\n".join(sorted(paths)) + "\n")
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    myod = venv / "bin" / "myod"
    where = subprocess.run([str(python), "-c", "import myod; print(myod.__file__)"], cwd=elsewhere,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(venv)), where  # the installed copy, not the checkout
    version = subprocess.run([str(myod), "--version"], cwd=elsewhere, capture_output=True, text=True, timeout=60)
    assert version.stdout.strip() == "myod 0.1.0", version
    run = subprocess.run([str(myod), "--log-level", "error", "run", "--lockstep", "--duration", "5", "--no-zenoh"],
                         cwd=elsewhere, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    figures = summary_of(run.stdout)
    assert figures["state"] == "SAFE_HOLD (shutdown)" and figures["dislocations"] == "0"
    assert float(figures["motion_amplitude_x"]) > 0.05  # DEP moved the arm, through the shipped DBC
    scenario = subprocess.run([str(myod), "--log-level", "error", "run", "--scenario", "pendulum", "--backend", "sim",
                               "--lockstep", "--duration", "2", "--no-zenoh"], cwd=elsewhere,
                              capture_output=True, text=True, timeout=300)
    assert scenario.returncode == 0, scenario.stderr
