"""The measures behind every claim about the arm's behaviour: pure functions on arrays.

Each has a known answer on synthetic data in tests/test_measures.py (a circle, a line, a precessing line,
noise, a phase-locked pair, DEP fed with a rotation), so a number in the experiments report means what
its name says. ``myod analyze`` and ``tools/experiments.py`` use only these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PEAK_BAND = 0.1  # a spectral peak's band: +-10 % of its frequency (at least +-2 frequency bins)
DOMINANT_SHARE = 0.3  # a peak dominates when its band holds this share of the signal's power
MOTION_BAND_HZ = 10.0  # eigenvalue pairs above this rotate faster than the arm can move: noise, not motion


def _detrended(signal: np.ndarray) -> np.ndarray:
    signal = np.nan_to_num(np.asarray(signal, dtype=float) - np.nanmean(signal))
    return signal


def power_spectrum(signal: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies, power) of a detrended, Hann-windowed signal, without the DC bin."""
    signal = _detrended(signal)
    power = np.abs(np.fft.rfft(signal * np.hanning(len(signal)))) ** 2
    return np.fft.rfftfreq(len(signal), 1.0 / rate_hz)[1:], power[1:]


def band_share(freqs: np.ndarray, power: np.ndarray, centre_hz: float, band: float = PEAK_BAND) -> float:
    """Share of the power within +-``band`` (relative) of ``centre_hz``, at least +-2 bins wide."""
    total = float(power.sum())
    if total <= 0 or centre_hz <= 0:
        return 0.0
    half_width = max(band * centre_hz, 2.0 * (freqs[1] - freqs[0]) if len(freqs) > 1 else 0.0)
    return float(power[np.abs(freqs - centre_hz) <= half_width].sum() / total)


def dominant_frequency(signal: np.ndarray, rate_hz: float) -> float:
    """Frequency (Hz) of the largest spectral peak (0 for no motion). Says nothing about how much of the
    motion the peak carries: ``spectral_peak`` does."""
    if len(signal) < 4 or not np.any(_detrended(signal)):
        return 0.0
    freqs, power = power_spectrum(signal, rate_hz)
    return float(freqs[np.argmax(power)])


@dataclass(frozen=True)
class Peak:
    frequency_hz: float  # the largest peak's frequency
    share: float  # the share of the power in its band
    lowest_hz: float = 0.0  # two cycles in the signal's length: slower "peaks" are drift

    @property
    def dominant(self) -> bool:
        """One rhythm carries the motion (broadband noise never does, nor a drift too slow to repeat)."""
        return self.share >= DOMINANT_SHARE and self.frequency_hz >= self.lowest_hz


def spectral_peak(signal: np.ndarray, rate_hz: float) -> Peak:
    """The largest spectral peak and the share of power it carries."""
    if len(signal) < 8 or not np.any(_detrended(signal)):
        return Peak(0.0, 0.0)
    freqs, power = power_spectrum(signal, rate_hz)
    f = float(freqs[np.argmax(power)])
    return Peak(f, band_share(freqs, power, f), 2.0 * rate_hz / len(signal))


def share_near(signal: np.ndarray, rate_hz: float, frequency_hz: float, band: float = PEAK_BAND) -> float:
    """Share of a signal's power within +-``band`` of ``frequency_hz`` (a load's own frequency)."""
    if len(signal) < 8 or not np.any(_detrended(signal)):
        return 0.0
    return band_share(*power_spectrum(signal, rate_hz), frequency_hz, band)


def _centred(x: np.ndarray) -> np.ndarray:
    """Each sensor less its mean, missing readings (NaN) as 0; a sensor with no reading at all is 0."""
    x = np.asarray(x, float)
    finite = np.isfinite(x)
    mean = np.where(finite, x, 0.0).sum(axis=0) / np.maximum(finite.sum(axis=0), 1)
    return np.where(finite, x - mean, 0.0)


def principal_signal(x: np.ndarray) -> np.ndarray:
    """The sensors' first principal component: one signal that carries the common motion."""
    x = _centred(x)
    if not np.any(x):
        return x[:, 0]
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    return x @ vt[0]


def principal_direction(x: np.ndarray) -> np.ndarray:
    """The unit direction (in sensor space) of the sensors' largest motion."""
    x = _centred(x)
    return np.linalg.svd(x, full_matrices=False)[2][0]


def direction_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """|cos| between the principal motion directions of two stretches of sensor data (1: the same pattern)."""
    return float(abs(principal_direction(a) @ principal_direction(b)))


def lag_s(a: np.ndarray, b: np.ndarray, rate_hz: float, max_lag_s: float) -> float | None:
    """How long ``b`` follows ``a`` (s; negative: leads), the peak of their cross-correlation within
    +-``max_lag_s``; None when either does not move."""
    a, b = _detrended(a), _detrended(b)
    m = len(a)
    lag_range = min(int(max_lag_s * rate_hz), m // 4)
    if not np.any(a) or not np.any(b) or lag_range < 1:
        return None
    corr = [np.dot(a[: m - k], b[k:]) if k >= 0 else np.dot(a[-k:], b[: m + k])
            for k in range(-lag_range, lag_range + 1)]
    return (int(np.argmax(corr)) - lag_range) / rate_hz


def windowed(n: int, window: int) -> range:
    """Starts of half-overlapping windows of ``window`` samples over ``n``."""
    return range(0, max(1, n - window + 1), max(1, window // 2))


def lag_spread_s(a: np.ndarray, b: np.ndarray, rate_hz: float, window_s: float, max_lag_s: float) -> float:
    """Spread (standard deviation, s) of the lag of ``b`` behind ``a`` over windows of ``window_s``:
    near 0 when the two are locked in phase; inf when no window has a lag."""
    n = int(window_s * rate_hz)
    lags = [lag_s(a[i:i + n], b[i:i + n], rate_hz, max_lag_s) for i in windowed(len(a), n)]
    lags = [v for v in lags if v is not None]
    return float(np.std(lags)) if len(lags) >= 2 else float("inf")


def orbit_ratio(xy: np.ndarray) -> float:
    """Minor/major axis ratio of a planar path about its mean (1: a circle, 0: a line)."""
    if len(xy) < 3:
        return 0.0
    eig = np.linalg.eigvalsh(np.cov((xy - xy.mean(axis=0)).T))
    return float(np.sqrt(max(eig[0], 0.0) / eig[1])) if eig[1] > 0 else 0.0


def orbit_ratios(xy: np.ndarray, rate_hz: float, period_s: float, periods: float = 2.5) -> np.ndarray:
    """``orbit_ratio`` over half-overlapping windows of a few periods: a line whose direction turns
    slowly looks round when pooled over a long time, but not window by window."""
    n = max(3, int(periods * period_s * rate_hz))
    if len(xy) < n:
        return np.zeros(0)
    return np.array([orbit_ratio(xy[i:i + n]) for i in windowed(len(xy), n)])


@dataclass(frozen=True)
class Rotation:
    frequency_hz: float  # how fast the pair turns: arg(lambda) per theta steps, in Hz
    magnitude: float  # |lambda|
    share: float  # |lambda| over the largest |lambda| of the matrix


def rotations(eigenvalues: np.ndarray, rate_hz: float, theta: int = 1,
              max_hz: float = MOTION_BAND_HZ) -> list[Rotation]:
    """The complex pairs of L-bar (C learnt with M = I: a map of the sensor velocities ``theta`` steps
    ahead, DEP's time lag) that turn slower than ``max_hz``, largest first. A pair turning by arg(lambda)
    in ``theta`` steps is a rotation of the velocities at arg * rate / (2 pi theta) Hz; pairs near the
    top of that band (half the rate, at theta = 1) are noise."""
    eigenvalues = np.asarray(eigenvalues, dtype=complex)
    if not len(eigenvalues):
        return []
    largest = float(np.max(np.abs(eigenvalues)))
    if largest <= 0:
        return []
    pairs = [e for e in eigenvalues if e.imag > 1e-12]
    found = [Rotation(float(np.angle(e)) * rate_hz / (2 * np.pi * theta), float(abs(e)), float(abs(e)) / largest)
             for e in pairs]
    return sorted((r for r in found if r.frequency_hz <= max_hz), key=lambda r: -r.magnitude)


def dominant_rotation(eigenvalues: np.ndarray, rate_hz: float, theta: int = 1,
                      min_share: float = 0.9) -> Rotation | None:
    """The pair that leads L-bar (|lambda| at least ``min_share`` of the largest eigenvalue), if it turns
    in the motion band; None when the leading eigenvalue is real (no rotation carries the motion)."""
    found = rotations(eigenvalues, rate_hz, theta)
    return found[0] if found and found[0].share >= min_share else None


def longest_run(flags: np.ndarray) -> int:
    """The longest run of consecutive True values."""
    longest = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    return longest


def rhythm(signal: np.ndarray, rate_hz: float, frequency_hz: float) -> tuple[float, float]:
    """A signal's component at ``frequency_hz``: (its amplitude, its share of the whole swing: 1 for a
    sine at that frequency, near 0 for anything else). Meant for windows of a whole number of periods."""
    signal = _detrended(signal)
    rms = float(np.sqrt(np.mean(signal**2))) if len(signal) else 0.0
    if rms <= 0:
        return 0.0, 0.0
    t = np.arange(len(signal)) / rate_hz
    amplitude = 2 * abs(np.mean(signal * np.exp(-2j * np.pi * frequency_hz * t)))
    return float(amplitude), float(amplitude / (np.sqrt(2) * rms))


def rhythm_kept_s(signal: np.ndarray, rate_hz: float, frequency_hz: float, start: int, amplitude: float, *,
                  periods: float = 2.0, threshold: float = 0.5) -> float:
    """How long after sample ``start`` a rhythm of ``amplitude`` (an imposed one, after the release) is
    kept: time from ``start`` to the centre of the first window of ``periods`` periods (stepping a quarter
    period) in which the component falls below ``threshold`` of that amplitude or of the swing; 0 if the
    first window already fails. A rhythm of half the amplitude is not "kept"."""
    n = max(4, int(periods * rate_hz / frequency_hz))
    step = max(1, int(rate_hz / frequency_hz / 4))
    i = start
    while i + n <= len(signal):
        size, share = rhythm(signal[i:i + n], rate_hz, frequency_hz)
        if size < threshold * amplitude or share < threshold:
            break
        i += step
    return (i - start + n / 2) / rate_hz if i > start else 0.0
