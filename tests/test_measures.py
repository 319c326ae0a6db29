"""Every measure of the experiments report on synthetic data with a known answer, before it says
anything about the arm: a circle, a line, a line whose direction turns, noise, a phase-locked pair,
and the project's own DEP fed with a rotation."""

from __future__ import annotations

import numpy as np
import pytest

from myod.analysis import measures
from myod.control.dep import DEP

RATE = 100.0


def times(seconds: float) -> np.ndarray:
    return np.arange(int(seconds * RATE)) / RATE


def circle(f_hz: float, seconds: float, radius: float = 0.1) -> np.ndarray:
    t = times(seconds)
    return radius * np.stack([np.cos(2 * np.pi * f_hz * t), np.sin(2 * np.pi * f_hz * t)], axis=1)


def precessing_line(f_hz: float, seconds: float, turn_s: float) -> np.ndarray:
    """A straight swing at f_hz whose direction turns once every turn_s (a pendulum pushed sideways)."""
    t = times(seconds)
    swing = 0.1 * np.sin(2 * np.pi * f_hz * t)
    heading = np.pi * t / turn_s  # a line turned by pi is the same line: one turn per turn_s
    return np.stack([swing * np.cos(heading), swing * np.sin(heading)], axis=1)


def test_a_circle_is_round_in_every_window_and_a_line_never():
    ratios = measures.orbit_ratios(circle(0.8, 20), RATE, period_s=1.25)
    assert len(ratios) >= 10 and ratios.min() > 0.98  # (2.5 periods: the extra half turn weighs a little)
    line = circle(0.8, 20) * [1, 0]
    assert measures.orbit_ratios(line, RATE, 1.25).max() < 1e-6


def test_a_precessing_line_looks_round_pooled_but_not_over_a_few_periods():
    """What a pooled measure reports as a circle: a swing whose direction keeps turning."""
    xy = precessing_line(0.8, 30, turn_s=15)
    assert measures.orbit_ratio(xy) > 0.8  # pooled over 30 s: "round"
    assert np.median(measures.orbit_ratios(xy, RATE, 1.25)) < 0.3  # over 2.5 periods: a line


def test_a_sine_has_a_dominant_peak_at_its_frequency_and_noise_has_none():
    t = times(30)
    sine = np.sin(2 * np.pi * 0.75 * t) + np.random.default_rng(0).normal(0, 0.1, len(t))
    peak = measures.spectral_peak(sine, RATE)
    assert peak.frequency_hz == pytest.approx(0.75, abs=1 / 30) and peak.dominant and peak.share > 0.8
    noise = measures.spectral_peak(np.random.default_rng(1).normal(size=len(t)), RATE)
    assert not noise.dominant and noise.share < 0.05
    drift = measures.spectral_peak(t**2, RATE)  # a slow change of posture, not a rhythm
    assert drift.share > 0.5 and not drift.dominant


def test_share_near_a_frequency_tells_a_locked_mode_from_one_elsewhere():
    t = times(30)
    slow = np.sin(2 * np.pi * 0.2 * t)
    assert measures.share_near(slow, RATE, 0.75) < 0.02  # power elsewhere: not locked to 0.75 Hz
    assert measures.share_near(slow + 0.5 * np.sin(2 * np.pi * 0.75 * t), RATE, 0.75) == pytest.approx(0.2, abs=0.03)
    assert measures.share_near(np.sin(2 * np.pi * 0.75 * t), RATE, 0.75) > 0.95
    white = np.random.default_rng(5).normal(size=len(t))  # flat spectrum: +-10 % of 25 Hz is a tenth of 0..50 Hz
    assert measures.share_near(white, RATE, 25.0) == pytest.approx(0.1, abs=0.02)


def test_a_phase_locked_pair_has_a_stable_lag_and_independent_noise_does_not():
    t = times(30)
    force = np.sin(2 * np.pi * 0.75 * t)
    command = np.sin(2 * np.pi * 0.75 * (t - 0.2))  # follows the force by 0.2 s
    assert measures.lag_s(force, command, RATE, 0.6) == pytest.approx(0.2, abs=0.011)
    assert measures.lag_spread_s(force, command, RATE, 5.0, 0.6) < 0.01
    # An inverted copy follows with positive correlation half a period (0.67 s) away, not at 0.2 s.
    assert measures.lag_s(force, -command, RATE, 0.6) == pytest.approx(0.2 - 1 / 1.5, abs=0.011)
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=len(t)).cumsum(), rng.normal(size=len(t)).cumsum()  # two unrelated random walks
    assert measures.lag_spread_s(a, b, RATE, 5.0, 0.6) > 0.1


def learnt_eigenvalues(x: np.ndarray, tau: float, theta: int = 1) -> np.ndarray:
    """DEP (M = I) fed with x for its whole length: the eigenvalues of the C it learnt (L-bar)."""
    dep = DEP(x.shape[1], x.shape[1], kappa=0.5, tau=tau, theta=theta)
    for row in x:
        dep.step(row)
    return np.linalg.eigvals(dep.C)


def in_sensor_space(xy: np.ndarray, n: int = 6, noise: float = 1e-4) -> np.ndarray:
    """A planar motion seen by n sensors (a fixed random mixing), with sensor noise."""
    rng = np.random.default_rng(3)
    mixing = np.linalg.qr(rng.normal(size=(n, n)))[0][:2]
    return xy @ mixing + rng.normal(0, noise, (len(xy), n))


def test_dep_fed_with_a_circle_learns_one_rotation_at_its_frequency_with_a_long_memory():
    x = in_sensor_space(circle(0.8, 60))
    rotation = measures.dominant_rotation(learnt_eigenvalues(x, tau=1000), RATE)
    assert rotation is not None and rotation.frequency_hz == pytest.approx(0.8, rel=0.05)
    assert len([r for r in measures.rotations(learnt_eigenvalues(x, tau=1000), RATE) if r.share > 0.5]) == 1


def test_with_a_time_lag_the_circle_turns_by_theta_steps_and_its_frequency_is_the_same():
    """With theta = 15 L-bar maps the velocities 0.15 s ahead: a 0.8 Hz circle turns 0.75 rad in that
    time, which read as one step's turn would be 12 Hz."""
    x = in_sensor_space(circle(0.8, 60))
    eigenvalues = learnt_eigenvalues(x, tau=1000, theta=15)
    rotation = measures.dominant_rotation(eigenvalues, RATE, theta=15)
    assert rotation is not None and rotation.frequency_hz == pytest.approx(0.8, rel=0.05)
    assert measures.rotations(eigenvalues, RATE, max_hz=50)[0].frequency_hz == pytest.approx(12.0, rel=0.05)


def test_with_a_memory_shorter_than_the_period_the_circle_gives_no_leading_rotation():
    """tau = 40 steps is 0.4 s, a third of the 1.25 s period: C sees an arc, nearly a line."""
    assert measures.dominant_rotation(learnt_eigenvalues(in_sensor_space(circle(0.8, 60)), tau=40), RATE) is None


def test_a_straight_oscillation_never_gives_a_rotation():
    line = circle(0.8, 60) * [1, 0]
    assert measures.dominant_rotation(learnt_eigenvalues(in_sensor_space(line), tau=1000), RATE) is None


def test_noise_pairs_near_nyquist_are_not_motion():
    """A pair turning by nearly pi per step (about 42 Hz at 100 Hz) is noise, however large."""
    noise_pair = 0.5 * np.exp(1j * np.pi * 0.84)
    eigenvalues = np.array([noise_pair, noise_pair.conjugate(), 0.49])
    assert measures.rotations(eigenvalues, RATE) == [] and measures.dominant_rotation(eigenvalues, RATE) is None
    slow_but_small = np.array([0.5 * np.exp(0.05j), 0.5 * np.exp(-0.05j), 1.0])  # a 0.8 Hz pair under a real one
    assert [round(r.frequency_hz, 3) for r in measures.rotations(slow_but_small, RATE)] == [0.796]
    assert measures.dominant_rotation(slow_but_small, RATE) is None  # it does not lead


def test_direction_similarity_of_the_same_and_of_orthogonal_patterns():
    x = in_sensor_space(circle(0.8, 20) * [1, 0])
    y = in_sensor_space(circle(0.8, 20) * [0, 1])
    assert measures.direction_similarity(x, x[::-1]) == pytest.approx(1.0, abs=1e-6)
    assert measures.direction_similarity(x, y) < 0.05


def test_a_rhythm_kept_for_15_s_after_a_release_is_measured_as_15_s_and_noise_keeps_none():
    t = times(60)
    release = int(20 * RATE)
    rng = np.random.default_rng(4)
    wander = 0.3 * rng.normal(size=len(t)).cumsum() / np.sqrt(len(t))  # a slow random walk
    kept_then_lost = np.where(t < 35, np.sin(2 * np.pi * 0.3 * t), 0.0) + wander
    assert measures.rhythm_kept_s(kept_then_lost, RATE, 0.3, release, amplitude=1.0) == pytest.approx(15.0, abs=1.0)
    assert measures.rhythm_kept_s(wander, RATE, 0.3, release, amplitude=1.0) == 0.0
    half = np.where(t < 35, 0.4 * np.sin(2 * np.pi * 0.3 * t), 0.0)
    assert measures.rhythm_kept_s(half, RATE, 0.3, release, amplitude=1.0) == 0.0  # too small to be the rhythm
    drowned = kept_then_lost + 3 * np.sin(2 * np.pi * 0.13 * t)  # the rhythm there, but most of the swing is not
    assert measures.rhythm_kept_s(drowned, RATE, 0.3, release, amplitude=1.0) == 0.0
    assert measures.rhythm(np.sin(2 * np.pi * 0.3 * t[:667]), RATE, 0.3) == pytest.approx((1.0, 1.0), abs=0.01)


def test_longest_run_of_flags():
    assert measures.longest_run(np.array([True, True, False, True, True, True, False])) == 3
    assert measures.longest_run(np.array([False, False])) == 0
