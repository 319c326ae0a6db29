"""What the arm does at one controller setting, and where self-excitation starts: the measures of
``myod explore`` (docs/explore.md).

A run is reduced to a few numbers taken over its settled part (the second half): how much the sensors
move, the dominant frequency and the share of the motion's power near it, how many independent
directions the motion has, how often a tendon was slack, how often the run left RUNNING. Over a sweep
of kappa the critical gain kappa_c is where the motion's amplitude rises through a few times the still
arm's own (its sensor noise). Every measure has a known answer in tests/test_explore.py (a circle, a
line, noise, and a loop whose critical gain is known).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from myod.analysis import measures

EXCITED_FACTOR = 4.0  # a sweep point moves by itself when its amplitude is this many times the still floor
CALM_SLACK = 0.05  # self-excited but calm: a tendon slack in at most this share of the cycles, and no trip


@dataclass(frozen=True)
class Behaviour:
    """One run's settled behaviour (its second half)."""

    amplitude: float  # mean standard deviation of the sensors x (x units; 1 = a motor's half range)
    dominant_hz: float  # the principal motion's dominant frequency
    peak_share: float  # the share of its power within +-20 % of that frequency
    modes: float  # effective number of motion directions: 1 a line, 2 a circle, n isotropic noise
    slack_share: float  # share of cycles with any tendon at zero tension (whole run)
    trips: int  # times the run left RUNNING after it first got there
    dislocations: int | None  # the simulator's count; None on a robot

    def as_dict(self) -> dict:
        return asdict(self)


def modes(x: np.ndarray) -> float:
    """The participation ratio of x's covariance eigenvalues, (sum l)^2 / sum l^2: how many directions
    share the motion evenly (1 for a line, 2 for a circle, n for isotropic noise in n sensors); 0 if
    nothing moves."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return 0.0
    eig = np.clip(np.linalg.eigvalsh(np.cov(x, rowvar=False).reshape(x.shape[1], x.shape[1])), 0, None)
    total = float(eig.sum())
    return 0.0 if total <= 0 else total * total / float((eig * eig).sum())


def amplitude(x: np.ndarray) -> float:
    """Mean standard deviation of the sensors over the window."""
    return float(np.mean(np.std(np.asarray(x, float), axis=0))) if len(x) else 0.0


def trips(states: list[str]) -> int:
    """Times the state went from RUNNING to anything else (the end of the run's shutdown ramp aside:
    give the states up to the end of the run proper)."""
    return sum(1 for a, b in zip(states, states[1:]) if a == "RUNNING" and b != "RUNNING")


def behaviour(x: np.ndarray, s: np.ndarray, states: list[str], rate_hz: float, alpha: float,
              dislocations: int | None = None) -> Behaviour:
    """The measures of one run: x, s (cycles x connected muscles), the state after each cycle."""
    x, s = np.asarray(x, float), np.asarray(s, float)
    settled = x[len(x) // 2:]
    peak = measures.spectral_peak(measures.principal_signal(settled), rate_hz)
    slack = float(np.mean(np.any(s <= -alpha + 1e-9, axis=1))) if len(s) else 0.0
    return Behaviour(amplitude=amplitude(settled), dominant_hz=peak.frequency_hz, peak_share=peak.share,
                     modes=modes(settled), slack_share=slack, trips=trips(states), dislocations=dislocations)


def critical_gain(kappas: list[float], amplitudes: list[float], *, floor: float | None = None) -> float | None:
    """Where self-excitation starts: the kappa at which the settled motion's amplitude rises through
    EXCITED_FACTOR times the still arm's (``floor``; default the sweep's smallest amplitude), interpolated
    in log amplitude between the last point below and the first above; only the run of excited points that
    reaches the sweep's largest kappa counts. Its resolution is the sweep's step near kappa_c. None: the
    sweep never moves, or moves already at its smallest kappa (kappa_c lies below it)."""
    order = np.argsort(kappas)
    k, a = np.asarray(kappas, float)[order], np.asarray(amplitudes, float)[order]
    threshold = EXCITED_FACTOR * max(float(a.min()) if floor is None else float(floor), 1e-12)
    above = a > threshold
    if not above[-1] or above.all():
        return None
    first = len(above) - int(np.argmin(above[::-1]))  # the first of the excited run that reaches the end
    low, high = math.log(max(a[first - 1], 1e-12)), math.log(a[first])
    share = (math.log(threshold) - low) / (high - low) if high > low else 1.0
    return float(k[first - 1] + (k[first] - k[first - 1]) * min(max(share, 0.0), 1.0))


def spread(values: list[float]) -> float:
    """(max - min) / mean: how far seeds' kappa_c lie apart, as a share of their mean."""
    values = np.asarray(values, float)
    return float((values.max() - values.min()) / values.mean()) if len(values) else math.nan


def calm_range(rows: list[dict], kappa_c: float | None, slack_limit: float = CALM_SLACK) -> tuple[float, float] | None:
    """The swept kappas from kappa_c up at which the arm moves by itself and stays calm in every seed: no
    trip, no dislocation, a tendon slack in at most ``slack_limit`` of the cycles; the range ends before
    the first kappa where a seed is not. ``rows``: the sweep's rows (dicts of Behaviour, with kappa).
    None without a kappa_c, or if the first excited kappa is already wild."""
    if kappa_c is None:
        return None
    calm = []
    for kappa in sorted({row["kappa"] for row in rows if row["kappa"] >= kappa_c}):
        at = [row for row in rows if row["kappa"] == kappa]
        if any(row["trips"] or row["dislocations"] or row["slack_share"] > slack_limit for row in at):
            break
        calm.append(kappa)
    return (calm[0], calm[-1]) if calm else None


def summarise(rows: list[dict], **about: object) -> dict:
    """The sweep's JSON table: every run's row, and per tau kappa_c per seed (runs that tripped left out),
    their mean and spread, and the calm range."""
    by_tau = []
    for tau in sorted({row["tau"] for row in rows}):
        at_tau = [row for row in rows if row["tau"] == tau]
        per_seed = []
        for seed in sorted({row["seed"] for row in at_tau}):
            # a run that tripped is left out: its second half measures the hold, not what the arm did
            runs = [row for row in at_tau if row["seed"] == seed and not row["trips"]]
            per_seed.append(critical_gain([r["kappa"] for r in runs], [r["amplitude"] for r in runs])
                            if len(runs) >= 2 else None)
        found = [v for v in per_seed if v is not None]
        kappa_c = float(np.mean(found)) if found else None
        by_tau.append({"tau": tau, "kappa_c": kappa_c, "kappa_c_per_seed": per_seed,
                       "kappa_c_spread": spread(found) if found else None,
                       "calm_range": calm_range(at_tau, kappa_c)})
    return {"schema": "myod.explore/1", **about, "excited_factor": EXCITED_FACTOR, "calm_slack": CALM_SLACK,
            "by_tau": by_tau, "rows": rows}


def figure(report: dict, path) -> None:  # noqa: ANN001 - a Path
    """One figure of the sweep: amplitude (with kappa_c), dominant frequency and share, modes, slack."""
    from myod.analysis.analyze import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, entry in enumerate(report["by_tau"]):
        colour = colours[n % len(colours)]
        rows = [row for row in report["rows"] if row["tau"] == entry["tau"]]
        for seed in sorted({row["seed"] for row in rows}):
            run = sorted((row for row in rows if row["seed"] == seed), key=lambda row: row["kappa"])
            k = [row["kappa"] for row in run]
            label = f"tau {entry['tau']:g}" if seed == run[0]["seed"] and seed == rows[0]["seed"] else None
            axes[0, 0].semilogy(k, [row["amplitude"] for row in run], "o-", color=colour, alpha=0.6, label=label)
            axes[0, 1].scatter(k, [row["dominant_hz"] for row in run], s=[10 + 80 * row["peak_share"] for row in run],
                               color=colour, alpha=0.6)
            axes[1, 0].plot(k, [row["modes"] for row in run], "o-", color=colour, alpha=0.6)
            axes[1, 1].plot(k, [100 * row["slack_share"] for row in run], "o-", color=colour, alpha=0.6)
        if entry["kappa_c"] is not None:
            for ax in axes.flat:
                ax.axvline(entry["kappa_c"], color=colour, ls="--", lw=1)
    axes[0, 0].set(ylabel="motion amplitude (mean std of x)", title="kappa_c (dashed): where the arm starts moving")
    axes[0, 0].legend()
    axes[0, 1].set(ylabel="dominant frequency, Hz", title="dot size: share of the power near it")
    axes[1, 0].set(ylabel="modes (motion directions)", xlabel="kappa")
    axes[1, 1].set(ylabel="cycles with a slack tendon, %", xlabel="kappa")
    about = f"{report.get('backend')}, {report.get('scenario') or 'free arm'}, {report.get('duration_s'):g} s a run"
    fig.suptitle(f"myod explore: {about}, second half measured")
    fig.tight_layout()
    fig.savefig(path, dpi=75)
    plt.close(fig)


def synthetic_loop(gain: float, steps: int, *, critical: float = 1.0, omega: float = 2 * math.pi * 0.05,
                   noise: float = 1e-3, seed: int = 0) -> np.ndarray:
    """A loop whose critical gain is exactly ``critical``: x_{t+1} = tanh((gain / critical) R(omega) x_t)
    + noise, in the plane. Its linear part has eigenvalues (gain / critical) e^{+-i omega}: below
    ``critical`` the noise decays (x stays near 0), above it a rotation at omega / 2 pi cycles per step
    grows until tanh bounds it (a Neimark-Sacker onset, the kind DEP's self-excitation is)."""
    rng = np.random.default_rng(seed)
    c, s = math.cos(omega), math.sin(omega)
    rotation = (gain / critical) * np.array([[c, -s], [s, c]])
    x = np.zeros((steps, 2))
    x[0] = rng.normal(0, noise, 2)
    for t in range(steps - 1):
        x[t + 1] = np.tanh(rotation @ x[t]) + rng.normal(0, noise, 2)
    return x
