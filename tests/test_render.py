"""``myod render``: a playable H.264 video of a simulated run, the arm moving, its tendons coloured by
tension; a recording without a pose is refused with the reason. (How long it takes: tools/bench.py.)"""

from __future__ import annotations

import json
import subprocess
import sys

import av
import numpy as np
import pytest

from conftest import REPO
from myod.config import ConfigError
from myod.interfaces.record import Recorder

MYOD = [sys.executable, "-m", "myod.cli"]


def _frames(path) -> tuple[str, list[np.ndarray], float]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
        return stream.codec_context.name, frames, float(stream.average_rate)


@pytest.mark.slow
def test_render_writes_a_playable_video_of_a_10_s_recording(tmp_path):
    recording, video = tmp_path / "run.mcap", tmp_path / "run.mp4"
    run = subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--duration", "10", "--no-zenoh",
                                 "--record", str(recording)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    proc = subprocess.run(MYOD + ["render", str(recording), "--out", str(video), "--size", "320x240"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    codec, frames, fps = _frames(video)
    assert codec == "h264" and fps == 30
    assert 10 * 30 <= len(frames) <= 12 * 30  # 10 s and the shutdown ramp
    assert frames[0].shape == (240, 320, 3)
    assert np.abs(frames[0].astype(int) - frames[len(frames) // 2]).mean() > 0.05  # the arm moved
    for frame in (frames[0], frames[-1]):
        scene = frame[:-16]  # above the legend, whose middle square is the same green
        r, g, b = (scene[..., i].astype(int) for i in range(3))
        assert ((g > 120) & (g > r + 60) & (g > b + 60)).sum() > 20  # tendons near pretension: green
    first = frames[0].astype(int)
    assert (first[2:14, 4:70].min(axis=2) > 150).sum() > 20  # the robot time, written at the top left
    square = first[-12:-4, 6:14].mean(axis=(0, 1))  # the legend's first square: slack is blue
    assert square[2] > 150 and square[0] < 100


def test_render_refuses_a_recording_without_a_pose(tmp_path):
    from sim_backend.render import render

    path = tmp_path / "real-arm.mcap"
    recorder = Recorder(path, "arm", (REPO / "configs" / "motorboard-tcp.yaml").read_text())  # a real arm's
    recorder.write("state", "myod.state/1", '{"time": 0.0, "s": [0.0]}', 0.0)
    recorder.close()
    with pytest.raises(ConfigError, match="no simulator pose in it"):
        render(path, tmp_path / "out.mp4")
    assert not (tmp_path / "out.mp4").exists()


def test_render_names_a_bad_size(tmp_path):
    proc = subprocess.run(MYOD + ["render", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "x.mp4"),
                                  "--size", "641x480"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--size: 641x480: even numbers" in proc.stderr


@pytest.mark.parametrize("command", ["render", "analyze"])
def test_a_recording_that_is_not_there_is_one_line_and_exit_2(tmp_path, command):
    """No traceback and no third-party chatter (PyOpenGL's INFO about its accelerator): the file, the reason."""
    out = ["--out", str(tmp_path / ("x.mp4" if command == "render" else "report"))]
    proc = subprocess.run(MYOD + [command, str(tmp_path / "missing.mcap"), *out], capture_output=True, text=True,
                          timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"myod {command}: ") and "missing.mcap" in lines[0] and "No such file" in lines[0]


@pytest.mark.slow
def test_render_reports_its_progress_frame_by_frame_to_the_end(tmp_path):
    """myod render shows a progress bar (a log line every few seconds without a terminal) from this hook.
    (In a process of its own: MuJoCo's OpenGL back end is chosen when it is first imported.)"""
    recording = tmp_path / "run.mcap"
    run = subprocess.run(MYOD + ["run", "--backend", "sim", "--lockstep", "--duration", "1", "--no-zenoh",
                                 "--record", str(recording)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    script = ("import json, sys\nfrom sim_backend.render import render\ncalls = []\n"
              "frames = render(sys.argv[1], sys.argv[2], fps=10, width=64, height=48, "
              "progress=lambda done, total: calls.append([done, total]))\nprint(json.dumps([frames, calls]))")
    proc = subprocess.run([sys.executable, "-c", script, str(recording), str(tmp_path / "run.mp4")],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    frames, calls = json.loads(proc.stdout.splitlines()[-1])
    assert calls == [[k, frames] for k in range(1, frames + 1)] and frames >= 10
