"""``myod render``: a video of a simulated run from its recording, drawn by MuJoCo's offscreen renderer
with every tendon coloured by its spring's tension (the colours of the Foxglove scene).

The recording holds what is needed: its config (the arm and the scenario's load, so the very model is
rebuilt), the simulator's pose (``qpos`` in ``ground_truth``) and the springs (``s`` in ``state``). A
recording of the real arm has no pose and is refused. Offscreen OpenGL comes from EGL by default
(``MUJOCO_GL``, set before MuJoCo is imported; ``osmesa`` also works); H.264 from PyAV's FFmpeg.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # no display needed; must precede the first import of mujoco

import av  # noqa: E402
import mujoco  # noqa: E402

from myod.config import Config, ConfigError, parse_config, parse_yaml  # noqa: E402
from myod.interfaces.foxglove_messages import tension_rgba  # noqa: E402
from myod.interfaces.record import RecordingReader  # noqa: E402
from sim_backend.arm import VirtualArm  # noqa: E402
from sim_backend.scene import tendon_ids  # noqa: E402

log = logging.getLogger(__name__)


@dataclass
class Track:
    """The recording's pose and springs, sampled at its own cycles."""

    config: Config
    pose_time: np.ndarray
    qpos: np.ndarray  # one row per ground_truth message
    mocap_pos: np.ndarray | None  # the same, where the scenario moves a body (a hand) itself
    spring_time: np.ndarray
    s: np.ndarray  # one row per state message, config order


def _numbers(value: object, n: int | None = None, nullable: bool = False) -> bool:
    """A list of ``n`` numbers (``nullable``: or nulls, a sensor with no reading, read as NaN)."""
    return isinstance(value, list) and (n is None or len(value) == n) and all(
        (isinstance(v, (int, float)) and not isinstance(v, bool)) or (nullable and v is None) for v in value)


def load_track(path: str | Path, partial: bool = False) -> Track:
    """The pose and spring track of a recording; messages of another shape are skipped and counted."""
    reader = RecordingReader(path, partial)
    attached = reader.attachments().get("config.yaml")
    if attached is None:
        raise ConfigError(f"{path}: holds no config (not a myod run --record file?)")
    config = parse_config(parse_yaml(attached, str(path)), f"{path} (config.yaml)")
    pose_time, qpos, mocap, spring_time, s = [], [], [], [], []
    n, skipped = len(config.muscles), 0
    for topic, _, message in reader.messages():
        if not _numbers([message.get("time")]):
            skipped += topic.endswith(("/ground_truth", "/state"))
        elif topic.endswith("/ground_truth") and "qpos" in message:
            mocap_pos = message.get("mocap_pos")
            if _numbers(message["qpos"], len(qpos[0]) if qpos else None) and (
                    mocap_pos is None or (isinstance(mocap_pos, list) and all(_numbers(p, 3) for p in mocap_pos))):
                pose_time.append(message["time"])
                qpos.append(message["qpos"])
                mocap.append(mocap_pos)
            else:
                skipped += 1
        elif topic.endswith("/state"):
            if _numbers(message.get("s"), n, nullable=True):
                spring_time.append(message["time"])
                s.append(message["s"])
            else:
                skipped += 1
    if skipped:
        log.warning("%s: skipped %d malformed message(s)", path, skipped)
    if not qpos:
        raise ConfigError(f"{path}: no simulator pose in it (ground_truth with qpos): only recordings of the "
                          "virtual arm (backends sim, sim-can, sim-motor, recorded by myod run --record) can be "
                          "rendered; the real arm's joints are not measured")
    mocap_pos = np.array(mocap, dtype=float) if all(m is not None for m in mocap) else None
    return Track(config, np.array(pose_time), np.array(qpos), mocap_pos, np.array(spring_time),
                 np.array(s, dtype=float))


def _arm(config: Config) -> VirtualArm:
    options = config.backend_options()
    scenario = getattr(options, "scenario", None)
    parts = options.arm_parts() if hasattr(options, "arm_parts") else {}
    return VirtualArm(disconnected=[m.name for m in config.muscles if not m.connected], scenario=scenario, **parts)


FILL = 0.75  # of the frame's height: the arm's whole reach over the recording, with a margin
MARGIN_M = 0.08


def _camera(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray) -> mujoco.MjvCamera:
    """From the front and a little to the side, aimed at the middle of everywhere the arm's links went in
    the recording (every pose's kinematics), as close as lets that span fill FILL of the frame's height."""
    seen = []
    for pose in qpos[::max(1, len(qpos) // 200)]:
        data.qpos[:] = pose
        mujoco.mj_kinematics(model, data)
        seen.append(data.xpos[1:].copy())  # every body but the world
    points = np.concatenate(seen)
    low, high = points.min(axis=0) - MARGIN_M, points.max(axis=0) + MARGIN_M
    span = float(max(high[2] - low[2], np.linalg.norm(high[:2] - low[:2])))
    camera = mujoco.MjvCamera()
    camera.lookat[:] = 0.5 * (low + high)
    camera.distance = span / FILL / (2 * np.tan(np.radians(model.vis.global_.fovy) / 2))
    camera.azimuth, camera.elevation = 150.0, -10.0
    return camera


LEGEND = (("slack", -1.0), ("pretension", 0.0), ("full scale", 1.0))  # s as a multiple of its side's span


def annotated(pixels: np.ndarray, t: float, alpha: float) -> np.ndarray:
    """The frame with the robot time at the top left and the tendons' colour scale at the bottom."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(pixels)
    draw = ImageDraw.Draw(image)
    draw.text((6, 4), f"t {t:7.2f} s", fill=(230, 230, 230))
    x, y = 6, image.height - 14
    for label, side in LEGEND:
        s = side * (alpha if side < 0 else 1.0 - alpha)
        colour = tuple(int(255 * c) for c in tension_rgba(s, alpha)[:3])
        draw.rectangle((x, y + 2, x + 8, y + 10), fill=colour)
        draw.text((x + 12, y), label, fill=(230, 230, 230))
        x += 18 + int(draw.textlength(label))
    return np.asarray(image)


def render(path: str | Path, out: str | Path, fps: int = 30, width: int = 640, height: int = 480,
           start_s: float | None = None, end_s: float | None = None, partial: bool = False,
           progress: Callable[[int, int], None] | None = None) -> int:
    """Writes the video; returns its number of frames. ``progress(done, total)`` after each frame."""
    if width % 2 or height % 2 or not 16 <= width <= 3840 or not 16 <= height <= 2160:
        raise ConfigError(f"--size: {width}x{height}: even numbers, 16x16 up to 3840x2160 (H.264 needs even sizes)")
    if not 1 <= fps <= 120:
        raise ConfigError(f"--fps: {fps}: 1 to 120")
    track = load_track(path, partial)
    arm = _arm(track.config)
    model, data = arm.model, arm.data
    if track.qpos.shape[1] != model.nq:
        raise ConfigError(f"{path}: its pose has {track.qpos.shape[1]} coordinates, the model built from its "
                          f"config {model.nq} (recorded by another version of the virtual arm?)")
    tendons, alpha = tendon_ids(model, arm.model_order(track.config.muscle_names)), track.config.sensors.alpha
    model.tendon_width[tendons] = np.maximum(model.tendon_width[tendons], 0.005)
    first, last = track.pose_time[0], track.pose_time[-1]
    start = first if start_s is None else max(first, start_s)
    end = last if end_s is None else min(last, end_s)
    times = np.arange(start, end + 1e-9, 1.0 / fps)
    if len(times) == 0:
        raise ConfigError(f"--start/--end: the recording spans {first:.2f} .. {last:.2f} s")
    # Software OpenGL: a 1024 px shadow map and 2x multisampling halve the time of MuJoCo's defaults (4096, 4x).
    model.vis.quality.shadowsize, model.vis.quality.offsamples = 1024, 2
    renderer = mujoco.Renderer(model, height, width)
    camera = _camera(model, data, track.qpos)
    with av.open(str(out), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": "23", "preset": "veryfast"}
        for done, t in enumerate(times, 1):
            pose = max(0, int(np.searchsorted(track.pose_time, t, side="right")) - 1)  # the last at or before t
            springs = max(0, int(np.searchsorted(track.spring_time, t, side="right")) - 1)
            data.qpos[:] = track.qpos[pose]
            if track.mocap_pos is not None:
                data.mocap_pos[:] = track.mocap_pos[pose]
            mujoco.mj_forward(model, data)
            if len(track.s):
                for k, tendon in enumerate(tendons):
                    model.tendon_rgba[tendon] = tension_rgba(track.s[springs, k], alpha)
            renderer.update_scene(data, camera)
            frame = av.VideoFrame.from_ndarray(annotated(renderer.render(), t, alpha), format="rgb24")
            container.mux(stream.encode(frame))
            if progress is not None:
                progress(done, len(times))
        container.mux(stream.encode())
    renderer.close()
    return len(times)
