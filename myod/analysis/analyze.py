"""``myod analyze FILE.mcap --out DIR``: the paper's analyses of a recording, as PNG figures and a JSON
summary.

(a) sensor x and motor y of chosen muscles over time; (b) the lag between spring tension s and motor
output y per muscle over time (sliding cross-correlation); (c) |Im| of the eigenvalues of L-bar (the
learnt C) averaged over 1 s, cumulatively (1, 1+2, 1+2+3, ...); (d) the C matrix at chosen times; (e) the
dominant frequency over time; (f) the orbit seen from above (ground truth, when recorded): the pendulum's
weight about the hand that holds its string when there is one, else the hand. The measures themselves
are in ``myod.analysis.measures``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from myod.analysis import measures
from myod.interfaces.record import RecordingReader
from myod.yaml_safe import load_yaml

log = logging.getLogger(__name__)

WINDOW_S = 5.0  # sliding windows for frequency and lag


@dataclass
class Recording:
    t: np.ndarray
    x: np.ndarray  # (steps, muscles)
    y: np.ndarray
    s: np.ndarray
    muscles: list[str]
    states: list[str]
    controller_t: np.ndarray
    C: list[np.ndarray]
    eigenvalues: list[np.ndarray]  # complex, of the normalised C (the matrix that acts)
    tip_t: np.ndarray
    tip: np.ndarray
    dislocations: int | None
    config: dict = field(default_factory=dict)
    truth: list[dict] = field(default_factory=list, repr=False)  # the ground-truth messages as recorded
    lbar: list[np.ndarray] = field(default_factory=list)  # complex, of the learnt C (L-bar); older files: none
    # Per state message: a meta-controller's signal was superimposed on y that cycle (imposed, not self-made).
    nudged: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def truth_series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) of one ground-truth field, e.g. weight_position_m; empty when not recorded."""
        rows = [(m["time"], m[key]) for m in self.truth if key in m]
        if not rows:
            return np.zeros(0), np.zeros((0,))
        return np.array([t for t, _ in rows]), np.array([v for _, v in rows], dtype=float)

    def between(self, t0: float, t1: float) -> "Recording":
        """The part of the recording with t0 <= t < t1 (states, controller and ground truth)."""
        keep = (self.t >= t0) & (self.t < t1)
        ck = (self.controller_t >= t0) & (self.controller_t < t1)
        tk = (self.tip_t >= t0) & (self.tip_t < t1)
        return Recording(self.t[keep], self.x[keep], self.y[keep], self.s[keep], self.muscles,
                         [s for s, k in zip(self.states, keep) if k], self.controller_t[ck],
                         [c for c, k in zip(self.C, ck) if k], [e for e, k in zip(self.eigenvalues, ck) if k],
                         self.tip_t[tk], self.tip[tk], self.dislocations, self.config,
                         [m for m in self.truth if t0 <= m["time"] < t1], [e for e, k in zip(self.lbar, ck) if k],
                         self.nudged[keep] if len(self.nudged) == len(self.t) else self.nudged)

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    @property
    def theta(self) -> int:
        """DEP's time lag in the recorded run (steps): L-bar maps the velocities this far ahead."""
        return int((self.config.get("dep") or {}).get("theta", 1))


def _vector(value: object, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(
        v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in value)


def _well_formed(kind: str, m: dict, n: int) -> bool:
    """Only what the analysis can use: a message of another shape is skipped and counted."""
    if not isinstance(m.get("time"), (int, float)) or isinstance(m.get("time"), bool):
        return False
    if kind == "state":
        return all(_vector(m.get(key), n) for key in ("x", "y", "s")) and isinstance(m.get("state"), str) \
            and isinstance(m.get("muscles"), list) and len(m["muscles"]) == n
    if kind == "controller":
        return isinstance(m.get("C"), list) and all(_vector(row, len(m["C"])) for row in m["C"]) and \
            isinstance(m.get("eigenvalues"), list) and all(_vector(v, 2) for v in m["eigenvalues"]) and \
            all(_vector(v, 2) for v in m.get("lbar_eigenvalues", []))
    if kind == "ground_truth":
        return _vector(m.get("tip_position_m"), 3)
    return True


def load(path: str | Path, progress=None, partial: bool = False) -> Recording:
    states, controller, truth = [], [], []
    skipped = 0
    reader = RecordingReader(path, partial)
    for topic, _, message in reader.messages():
        kind = topic.rsplit("/", 1)[-1]
        bucket = states if kind == "state" else controller if kind == "controller" else \
            truth if kind == "ground_truth" else None
        if bucket is not None:
            n = len(states[0]["muscles"]) if states else len(message.get("x") or [])
            if _well_formed(kind, message, n):
                bucket.append(message)
            else:
                skipped += 1
        if progress is not None:
            progress()
    if skipped:
        log.warning("%s: skipped %d malformed message(s)", path, skipped)
    if not states:
        raise ValueError(f"{path}: no state messages" + (f" ({skipped} malformed ones skipped)" if skipped else ""))
    nan = float("nan")
    as_array = lambda key: np.array([[nan if v is None else v for v in m[key]] for m in states])  # noqa: E731
    try:  # bounded (an alias bomb in a hostile file's config), as every config is read
        config = load_yaml(reader.attachments().get("config.yaml", b"{}")) or {}
    except ValueError as exc:
        log.warning("%s: its config attachment is not used: %s", path, str(exc).splitlines()[0])
        config = {}
    if not isinstance(config, dict):
        config = {}
    return Recording(
        t=np.array([m["time"] for m in states]), x=as_array("x"), y=as_array("y"), s=as_array("s"),
        muscles=states[0]["muscles"], states=[m["state"] for m in states],
        controller_t=np.array([m["time"] for m in controller]),
        C=[np.array(m["C"]) for m in controller],
        eigenvalues=[np.array([complex(re, im) for re, im in m["eigenvalues"]]) for m in controller],
        tip_t=np.array([m["time"] for m in truth]),
        tip=np.array([m["tip_position_m"] for m in truth]) if truth else np.zeros((0, 3)),
        dislocations=truth[-1].get("dislocations") if truth else None, config=config, truth=truth,
        lbar=[np.array([complex(re, im) for re, im in m["lbar_eigenvalues"]]) for m in controller
              if "lbar_eigenvalues" in m],
        nudged=np.array([m.get("nudge") is not None for m in states], bool))


FIGURE_STEP_S = 0.5  # the figures' curves slide their windows this far: enough points to read a curve


def windows(rec: Recording, step_s: float | None = None) -> tuple[int, range]:
    """The sliding windows of the per-window analyses: their length in samples and their starts (half
    overlapping, or ``step_s`` apart)."""
    n = max(8, int(WINDOW_S * rec.rate_hz))
    step = max(1, n // 2 if step_s is None else int(step_s * rec.rate_hz))
    return n, range(0, max(1, len(rec.t) - n + 1), step)


def spread(values: np.ndarray) -> float:
    """How much signals swing: the standard deviation of each column over time, averaged over columns."""
    return float(np.nanmean(np.nanstd(values, axis=0))) if len(values) > 1 else 0.0


def frequency_over_time(rec: Recording, step_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    n, starts = windows(rec, step_s)
    centres = np.array([rec.t[min(i + n // 2, len(rec.t) - 1)] for i in starts])
    freqs = np.array([measures.dominant_frequency(measures.principal_signal(rec.x[i:i + n]), rec.rate_hz)
                      for i in starts])
    return centres, freqs


def lag_over_time(rec: Recording, muscle: int, step_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lag (s) of the motor output y behind the spring tension s, per window (positive: y follows s)."""
    n, starts = windows(rec, step_s)
    centres, lags = [], []
    for i in starts:
        lag = measures.lag_s(rec.s[i:i + n, muscle], rec.y[i:i + n, muscle], rec.rate_hz, WINDOW_S / 4)
        if lag is not None:
            lags.append(lag)
            centres.append(rec.t[min(i + n // 2, len(rec.t) - 1)])
    return np.array(centres), np.array(lags)


def imaginary_parts_per_second(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Sorted |Im| of L-bar's eigenvalues (descending, each pair once), averaged over 1 s bins."""
    eigenvalues = rec.lbar if len(rec.lbar) == len(rec.controller_t) else rec.eigenvalues  # L-bar's if recorded
    if not eigenvalues:
        return np.zeros(0), np.zeros((0, 0))
    n = max(len(e) for e in eigenvalues)
    ims = np.array([np.pad(np.sort(np.abs(e.imag))[::-1], (0, n - len(e))) for e in eigenvalues])
    bins = np.floor(rec.controller_t).astype(int)
    seconds = np.unique(bins)
    return seconds.astype(float), np.array([ims[bins == b].mean(axis=0) for b in seconds])[:, ::2]


def leading_rotation(rec: Recording) -> measures.Rotation | None:
    """The leading rotation of L-bar at the end of the recording (None: its leading eigenvalue is real)."""
    return measures.dominant_rotation(rec.lbar[-1], rec.rate_hz, rec.theta) if rec.lbar else None


def pivot_orbit(rec: Recording) -> tuple[str, np.ndarray, np.ndarray]:
    """What circles, seen from above, relative to what it hangs from: (name, times, xy in metres): the
    pendulum's weight about the hand holding its string when there is one, else the hand about its mean."""
    t_w, weight = rec.truth_series("weight_position_m")
    if len(weight):
        tip = np.array([m["tip_position_m"] for m in rec.truth if "weight_position_m" in m])
        return "weight about the hand", t_w, (weight - tip)[:, :2]
    return "hand", rec.tip_t, rec.tip[:, :2] if len(rec.tip) else np.zeros((0, 2))


def longest_shaking(rec: Recording, min_hz: float = 0.5, min_spread: float = 0.1) -> float:
    """Longest stretch (s) of 5 s windows with a shaking mode: a dominant peak above ``min_hz`` and the
    sensors swinging (mean spread above ``min_spread``), rather than slow changes of posture."""
    n, starts = windows(rec)
    flags = []
    for i in starts:
        peak = measures.spectral_peak(measures.principal_signal(rec.x[i:i + n]), rec.rate_hz)
        flags.append(peak.dominant and peak.frequency_hz >= min_hz and spread(rec.x[i:i + n]) > min_spread)
    return measures.longest_run(np.array(flags)) * max(1, n // 2) / rec.rate_hz


def orbit_ratios(rec: Recording, period_s: float | None = None) -> np.ndarray:
    """``measures.orbit_ratios`` of the pivot orbit over 2.5 periods: ``period_s`` (a load's own), or
    the orbit's own dominant period."""
    _, t, xy = pivot_orbit(rec)
    if len(xy) < 16:
        return np.zeros(0)
    rate = 1.0 / float(np.median(np.diff(t)))
    if period_s is None:
        f = measures.dominant_frequency(measures.principal_signal(xy), rate)
        period_s = 1.0 / f if f > 0 else None
    return np.zeros(0) if period_s is None else measures.orbit_ratios(xy, rate, period_s)


def slack_fraction(rec: Recording) -> float:
    """Share of cycles in which any tendon was at zero tension (s at -alpha)."""
    alpha = rec.config.get("sensors", {}).get("alpha", 0.1)
    return float(np.mean(np.any(rec.s <= -alpha + 1e-9, axis=1))) if len(rec.s) else 0.0


def time_until_motion(rec: Recording, threshold: float = 0.1) -> float | None:
    """Time from the start to the first 1 s window in which the motor outputs y swing with a mean standard
    deviation above ``threshold`` (from C = 0, y starts at 0: this is when the controller found a motion);
    None: never."""
    n = max(2, int(rec.rate_hz))
    for i in range(0, len(rec.t) - n + 1, n // 2):
        window = rec.y[i:i + n]
        if np.isfinite(window).any() and spread(window) > threshold:
            return float(rec.t[i] - rec.t[0])
    return None


def summarise(rec: Recording) -> dict:
    moving = np.nanstd(rec.x, axis=1) if len(rec.x) else np.zeros(0)
    _, freqs = frequency_over_time(rec)
    peak = measures.spectral_peak(measures.principal_signal(rec.x), rec.rate_hz)
    rotation = leading_rotation(rec)
    ratios = orbit_ratios(rec)
    return {
        "duration_s": round(float(rec.t[-1] - rec.t[0]), 3),
        "states": len(rec.t),
        "rate_hz": round(rec.rate_hz, 2),
        "dominant_frequency_hz": round(peak.frequency_hz, 3),
        "dominant_peak_share": round(peak.share, 3),
        "dominant_frequency_per_window_hz": [round(float(f), 3) for f in freqs],
        "lbar_rotation_at_end_hz": None if rotation is None else round(rotation.frequency_hz, 3),
        "slack_fraction": round(slack_fraction(rec), 4),
        "safety_states": sorted(set(rec.states)),
        "dislocations": rec.dislocations,
        "sensor_spread_mean": round(float(np.nanmean(moving)), 4) if len(moving) else 0.0,
        "time_until_motion_s": time_until_motion(rec),
        "orbit_ratio_median": round(float(np.median(ratios)), 3) if len(ratios) else None,
    }


def _shade_states(ax, rec: Recording) -> None:
    """Grey spans where the robot was not RUNNING (held, paused, stopped), labelled once each."""
    states = np.array(rec.states)
    if not len(states):
        return
    changes = np.flatnonzero(states[1:] != states[:-1]) + 1
    starts, ends = np.r_[0, changes], np.r_[changes, len(states) - 1]
    labelled = set()
    for a, b in zip(starts, ends):
        if states[a] != "RUNNING":
            label = None if states[a] in labelled else states[a]
            labelled.add(states[a])
            ax.axvspan(rec.t[a], rec.t[b], color="0.85", zorder=0, label=label)


def _plot_sensor_motor(ax, rec: Recording, i: int, legend: bool = True, every: int = 1) -> None:
    _shade_states(ax, rec)
    ax.plot(rec.t[::every], rec.x[::every, i], label="x (sensor)")
    ax.plot(rec.t[::every], rec.y[::every, i], label="y (motor)", alpha=0.8)
    ax.set_ylabel(f"{rec.muscles[i]}\n(normalised)")
    if legend:
        ax.legend(loc="upper right")


def _plot_lags(ax, rec: Recording, muscles: list[int]) -> None:
    _shade_states(ax, rec)
    for i in muscles:
        centres, lags = lag_over_time(rec, i, FIGURE_STEP_S)
        ax.plot(centres, lags, lw=1, label=rec.muscles[i])
    ax.set(xlabel="time (s)", ylabel="lag (seconds)",
           title=f"lag of the motor signal y behind the spring tension ({WINDOW_S:g} s windows)")
    ax.legend(loc="upper right")


def _plot_eigenvalues(ax, rec: Recording) -> None:
    _shade_states(ax, rec)
    seconds, ims = imaginary_parts_per_second(rec)
    if len(seconds):
        cumulative = np.cumsum(ims, axis=1)
        for k in range(min(5, cumulative.shape[1])):
            ax.plot(seconds, cumulative[:, k], label="+".join(str(j + 1) for j in range(k + 1)))
        ax.legend(loc="upper left", title="eigenvalue pairs")
    ax.set(xlabel="time (s)", ylabel="sum of |Im| (1 s means)", title="imaginary parts of the eigenvalues of L-bar")


def _plot_frequency(ax, rec: Recording) -> None:
    _shade_states(ax, rec)
    centres, freqs = frequency_over_time(rec, FIGURE_STEP_S)
    ax.plot(centres, freqs, lw=1)
    ax.set(xlabel="time (s)", ylabel="frequency (Hz)", title=f"dominant frequency of the sensors ({WINDOW_S:g} s windows)")


def _plot_orbit(ax, rec: Recording, every: int = 1) -> bool:
    what, _, xy = pivot_orbit(rec)
    if not len(xy):
        return False
    ax.plot(xy[::every, 0], xy[::every, 1], lw=0.6)
    ax.plot(*xy[0], "o", color="tab:green", label="start")
    ax.plot(*xy[-1], "s", color="tab:red", label="end")
    ax.legend(loc="upper right")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{what} seen from above")
    ax.set_aspect("equal", adjustable="datalim")
    return True


def _plot_matrix(fig, ax, rec: Recording, k: int) -> None:
    """C at snapshot k with its colour bar and the muscles' short labels."""
    from myod.interfaces.tui.render import short_labels

    limit = max(1e-9, float(np.abs(rec.C[k]).max()))
    image = ax.imshow(rec.C[k], cmap="RdBu_r", vmin=-limit, vmax=limit)
    names = rec.muscles if len(rec.muscles) == len(rec.C[k]) else [str(j + 1) for j in range(len(rec.C[k]))]
    labels = short_labels(names)
    ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_title(f"C at {rec.controller_t[k]:.1f} s")
    fig.colorbar(image, ax=ax, shrink=0.8)


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figures(rec: Recording, out: Path, muscles: list[int] | None = None) -> list[Path]:
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    muscles = muscles or list(range(min(3, len(rec.muscles))))
    written = []

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

    fig, axes = plt.subplots(len(muscles), 1, figsize=(10, 2.2 * len(muscles)), sharex=True, squeeze=False)
    for k, (ax, i) in enumerate(zip(axes[:, 0], muscles)):
        _plot_sensor_motor(ax, rec, i, legend=k == 0)
    axes[-1, 0].set_xlabel("time (s)")
    save(fig, "a_sensor_motor.png")

    fig, ax = plt.subplots(figsize=(10, 3))
    _plot_lags(ax, rec, muscles)
    save(fig, "b_force_motor_lag.png")

    fig, ax = plt.subplots(figsize=(10, 3))
    _plot_eigenvalues(ax, rec)
    save(fig, "c_eigenvalues.png")

    if rec.C:
        picks = sorted({int(round(q * (len(rec.C) - 1))) for q in (0.25, 0.5, 0.75, 1.0)})
        fig, axes = plt.subplots(1, len(picks), figsize=(4.2 * len(picks), 4.0), squeeze=False)
        for ax, k in zip(axes[0], picks):
            _plot_matrix(fig, ax, rec, k)
        save(fig, "d_C_matrices.png")

    fig, ax = plt.subplots(figsize=(10, 3))
    _plot_frequency(ax, rec)
    save(fig, "e_dominant_frequency.png")

    fig, ax = plt.subplots(figsize=(5, 5))
    if _plot_orbit(ax, rec):
        save(fig, "f_orbit_from_above.png")
    else:
        plt.close(fig)
    return written


def overview(rec: Recording, path: Path, title: str, muscle: int = 0) -> Path:
    """One compact figure of a run (docs/experiments.md): a muscle's x and y, the dominant frequency,
    the eigenvalues' imaginary parts, and the orbit from above (lines thinned to 20 Hz: small files)."""
    plt = pyplot()
    fig = plt.figure(figsize=(11, 6))
    grid = fig.add_gridspec(3, 3)
    every = max(1, round(rec.rate_hz / 20))
    _plot_sensor_motor(fig.add_subplot(grid[0, :2]), rec, muscle, every=every)
    _plot_frequency(fig.add_subplot(grid[1, :2]), rec)
    _plot_eigenvalues(fig.add_subplot(grid[2, :2]), rec)
    _plot_orbit(fig.add_subplot(grid[:, 2]), rec, every=every)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    import io

    from PIL import Image  # matplotlib's own dependency

    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=72)
    plt.close(fig)
    Image.open(buffer).convert("RGB").quantize(colors=32).save(path, optimize=True)  # a third of the size
    return path


def analyze(path: str | Path, out: str | Path, muscles: list[int] | None = None, show_progress: bool = True,
            partial: bool = False) -> dict:
    from rich.progress import Progress

    out = Path(out)
    with Progress(transient=True, disable=not show_progress) as progress:
        task = progress.add_task(f"reading {Path(path).name}", total=None)
        rec = load(path, progress=lambda: progress.advance(task), partial=partial)
    summary = summarise(rec)
    summary["figures"] = [p.name for p in figures(rec, out, muscles)]
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
