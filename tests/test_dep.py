"""The DEP equations, pinned against hand-computed cases and a literal reading of the update rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from myod.control.dep import DEP


def test_first_steps_learn_nothing_and_output_tanh_of_bias():
    dep = DEP(2, 2, kappa=1.0, tau=2.0, bias=0.5)
    y0 = dep.step(np.array([0.3, -0.2]))   # t = 0: xdot_0 = 0, no xdot_{-1}
    y1 = dep.step(np.array([0.5, 0.1]))    # t = 1: xdot_1 exists, xdot_0 is no velocity
    assert np.array_equal(dep.C, np.zeros((2, 2)))
    assert np.allclose(y0, math.tanh(0.5)) and np.allclose(y1, math.tanh(0.5))


def test_one_update_by_hand():
    # x0 = (0, 0), x1 = (1, 0), x2 = (1, 1): xdot1 = (1, 0), xdot2 = (0, 1).
    # C = (outer(xdot2, xdot1) / (|xdot1|^2 + r) - 0) / tau = [[0, 0], [1/1.001/2, 0]].
    dep = DEP(2, 2, kappa=2.0, tau=2.0, r=1e-3, lam=1e-6)
    for x in ([0.0, 0.0], [1.0, 0.0]):
        dep.step(np.array(x))
    y = dep.step(np.array([1.0, 1.0]))
    c10 = 1.0 / 1.001 / 2.0
    assert dep.C == pytest.approx(np.array([[0.0, 0.0], [c10, 0.0]]), abs=1e-15)
    # Row 0 is zero; row 1 normalised to kappa * c10 / (c10 + lam) in column 0.
    assert y == pytest.approx([0.0, math.tanh(2.0 * c10 / (c10 + 1e-6) * 1.0)], abs=1e-15)


def test_second_update_decays_by_tau():
    # x3 = (3, 1): xdot3 = (2, 0), delayed xdot2 = (0, 1):
    # C += (outer((2,0),(0,1)) / (1 + r) - C) / tau
    dep = DEP(2, 2, kappa=1.0, tau=4.0, r=1e-3)
    for x in ([0.0, 0.0], [1.0, 0.0], [1.0, 1.0]):
        dep.step(np.array(x))
    c_before = dep.C.copy()
    dep.step(np.array([3.0, 1.0]))
    target = np.array([[0.0, 2.0 / 1.001], [0.0, 0.0]])
    assert dep.C == pytest.approx(c_before + (target - c_before) / 4.0, abs=1e-15)


def test_theta_delays_the_first_update():
    dep = DEP(2, 2, kappa=1.0, tau=1.0, theta=2)
    xs = [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]
    for x in xs:
        dep.step(np.array(x))
    assert not dep.C.any()  # t = 2: xdot_{t-2} = xdot_0 is not a velocity
    dep.step(np.array([4.0, 2.0]))  # t = 3: xdot3 = (3, 0), xdot1 = (1, 0); tau = 1 -> C = target
    assert dep.C == pytest.approx(np.array([[3.0 / 1.001, 0.0], [0.0, 0.0]]), abs=1e-15)


def test_model_matrix_maps_sensor_velocity_to_motor_space():
    M = np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])  # 2 motors, 3 sensors
    dep = DEP(3, 2, kappa=1.0, tau=1.0, M=M)
    for x in ([0, 0, 0], [1, 0, 0], [1, 1, 0]):
        y = dep.step(np.array(x, dtype=float))
    assert y.shape == (2,)
    # xdot2 = (0, 1, 0), xdot1 = (1, 0, 0): C = outer(M xdot2, xdot1) / 1.001 = [[1, 0, 0], [0, 0, 0]] / 1.001
    assert dep.C == pytest.approx(np.array([[1, 0, 0], [0, 0, 0]]) / 1.001, abs=1e-15)


def reference_dep(xs, *, kappa, tau, theta, r, lam, bias, M, period=None):
    """The equations read literally, with full history lists (slow, obvious)."""
    n_m, n_s = M.shape
    C, Cd, ys, xdots = np.zeros((n_m, n_s)), np.zeros((n_m, n_s)), [], []
    for t, x in enumerate(xs):
        xdots.append(np.zeros(n_s) if t == 0 else xs[t] - xs[t - 1])
        if t - theta >= 1:
            d = xdots[t - theta]
            C = C + (np.outer(M @ xdots[t], d) / (d @ d + r) - C) / tau
        norm = lambda A: kappa * A / (np.linalg.norm(A, axis=1, keepdims=True) + lam)  # noqa: E731
        pre = norm(C) @ x + bias
        if period is not None:
            h = period // 2
            if t - h - theta >= 1:
                d = xdots[t - h - theta]
                Cd = Cd + (np.outer(-M @ xdots[t - h], d) / (d @ d + r) - Cd) / tau
            if t - h >= 0:
                pre = pre + norm(Cd) @ xs[t - h]
        ys.append(np.tanh(pre))
    return np.array(ys), C, Cd


@pytest.mark.parametrize("period", [None, 6])
@pytest.mark.parametrize("theta", [1, 3])
def test_matches_literal_equations_on_a_random_trajectory(period, theta):
    rng = np.random.default_rng(7)
    xs = np.cumsum(rng.normal(0, 0.1, (60, 4)), axis=0)
    M = rng.normal(size=(4, 4))
    params = dict(kappa=1.7, tau=9.0, theta=theta, r=1e-3, lam=1e-6, bias=0.05, M=M)
    dep = DEP(4, 4, period=period, **params)
    ys = np.array([dep.step(x) for x in xs])
    ref_y, ref_C, ref_Cd = reference_dep(list(xs), period=period, **params)
    np.testing.assert_allclose(ys, ref_y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dep.C, ref_C, rtol=1e-12, atol=1e-14)
    if period:
        np.testing.assert_allclose(dep.Cd, ref_Cd, rtol=1e-12, atol=1e-14)


def test_periodicity_term_reinforces_a_periodic_signal():
    """In a periodic regime x_t = -x_{t-T/2}: the delay term adds to, not cancels, the direct term."""
    T = 20
    t = np.arange(200)
    xs = np.stack([np.sin(2 * np.pi * t / T), np.cos(2 * np.pi * t / T)], axis=1) * 0.1
    plain, periodic = DEP(2, 2, kappa=1.0, tau=10), DEP(2, 2, kappa=1.0, tau=10, period=T)
    for x in xs:
        y_plain, y_periodic = plain.step(x), periodic.step(x)
    assert np.all(np.abs(np.arctanh(y_periodic)) > 1.5 * np.abs(np.arctanh(y_plain)))


def test_kappa_and_tau_change_between_steps():
    dep = DEP(2, 2, kappa=1.0, tau=2.0)
    for x in ([0.0, 0.0], [1.0, 0.0], [1.0, 1.0]):
        y_k1 = dep.step(np.array(x))
    dep.kappa = 0.5
    dep.tau = 4.0
    c = dep.C.copy()
    y = dep.step(np.array([1.0, 1.0]))  # xdot = 0: C only decays, at the new tau
    assert dep.C == pytest.approx(c * (1 - 1 / 4.0))
    assert abs(np.arctanh(y[1])) == pytest.approx(0.5 * abs(np.arctanh(y_k1[1])), rel=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_rejected_and_changes_nothing(bad):
    dep = DEP(3, 3, kappa=1.0, tau=2.0)
    for x in ([0, 0, 0], [1, 0, 0], [1, 1, 0]):
        dep.step(np.array(x, dtype=float))
    C, t = dep.C.copy(), dep.t
    with pytest.raises(ValueError, match="finite"):
        dep.step(np.array([1.0, bad, 0.0]))
    assert np.array_equal(dep.C, C) and dep.t == t
    assert np.all(np.isfinite(dep.step(np.array([1.0, 1.0, 1.0]))))


def test_wrong_shapes_are_rejected():
    dep = DEP(3, 2, kappa=1.0, tau=2.0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        dep.step(np.zeros(2))
    with pytest.raises(ValueError, match="M must have shape"):
        DEP(3, 2, kappa=1.0, tau=2.0, M=np.eye(3))


@pytest.mark.parametrize("kwargs, message", [
    (dict(kappa=0.0), "kappa"), (dict(kappa=-1.0), "kappa"), (dict(kappa=np.nan), "kappa"),
    (dict(tau=0.5), "tau"), (dict(theta=0), "theta"), (dict(r=0.0), "r"), (dict(lam=-1.0), "lam"),
    (dict(period=5), "period"), (dict(period=0), "period"), (dict(period=-2), "period"),
    (dict(period=3.5), "period"), (dict(soft_start=-1), "soft_start"), (dict(soft_start=1.5), "soft_start"),
])
def test_invalid_parameters_are_rejected_naming_the_parameter(kwargs, message):
    params = dict(kappa=1.0, tau=2.0) | kwargs
    with pytest.raises(ValueError, match=rf"^{message} must"):
        DEP(2, 2, **params)


def test_rejected_live_change_keeps_the_old_value():
    dep = DEP(2, 2, kappa=1.0, tau=2.0)
    with pytest.raises(ValueError):
        dep.kappa = float("nan")
    assert dep.kappa == 1.0


def test_never_nan_for_still_or_huge_input():
    dep = DEP(3, 3, kappa=5.0, tau=1.0)
    for x in [np.zeros(3)] * 5 + [np.full(3, 1e150), np.full(3, -1e150), np.zeros(3)]:
        y = dep.step(x)
        assert np.all(np.isfinite(y)) and np.all(np.abs(y) <= 1)


def test_reset_forgets_everything():
    dep = DEP(2, 2, kappa=1.0, tau=2.0)
    for x in ([0.0, 0.0], [1.0, 0.0], [1.0, 1.0]):
        dep.step(np.array(x))
    dep.reset()
    assert not dep.C.any() and dep.t == 0
    assert np.array_equal(dep.step(np.array([5.0, 5.0])), np.zeros(2))


def test_soft_start_ramps_the_output_gain_in():
    """With soft_start = N, step t (t < N) outputs tanh((t + 1)/N * Cn x): the same C, a smaller gain."""
    rng = np.random.default_rng(5)
    plain, soft = DEP(3, 3, kappa=1.0, tau=5), DEP(3, 3, kappa=1.0, tau=5, soft_start=4)
    for t in range(8):
        x = rng.normal(size=3)
        y_plain, y_soft = plain.step(x), soft.step(x)
        assert np.array_equal(plain.C, soft.C)  # learning is untouched
        gain = min(1.0, (t + 1) / 4)
        assert np.allclose(np.arctanh(y_soft), gain * np.arctanh(y_plain))
    soft.reset()
    assert soft.step(np.ones(3)) == pytest.approx(np.zeros(3))  # a reset starts the ramp again (C = 0 too)


@pytest.mark.parametrize("period", [None, 6])
def test_state_and_restore_continue_bit_for_bit(period):
    import json

    rng = np.random.default_rng(2)
    xs = rng.normal(size=(40, 4))
    original = DEP(4, 4, kappa=1.3, tau=7, theta=2, period=period, soft_start=30)
    for x in xs[:20]:
        original.step(x)
    copy = DEP(4, 4, kappa=1.3, tau=7, theta=2, period=period, soft_start=30)
    copy.restore(json.loads(json.dumps(original.state())))  # as it travels in a recording
    for x in xs[20:]:
        assert np.array_equal(original.step(x), copy.step(x))
    with pytest.raises(ValueError, match="shape"):
        DEP(3, 3, kappa=1, tau=5).restore(original.state())


def test_a_state_saved_before_the_first_step_restores_to_a_fresh_controller():
    """A snapshot taken at once (``myod run`` stopped before its first cycle) resumes like a fresh start."""
    import json

    xs = np.random.default_rng(3).normal(size=(10, 3))
    fresh, restored = DEP(3, 3, kappa=1.3, tau=7), DEP(3, 3, kappa=1.3, tau=7)
    restored.restore(json.loads(json.dumps(DEP(3, 3, kappa=1.3, tau=7).state())))
    for x in xs:
        assert np.array_equal(fresh.step(x), restored.step(x))


def test_a_live_bias_change_shifts_the_output_and_zero_removes_it():
    dep = DEP(2, 2, kappa=1.0, tau=2.0)
    dep.set_bias(0.5)
    assert np.allclose(dep.step(np.zeros(2)), math.tanh(0.5))
    dep.set_bias(0.0)
    assert np.array_equal(dep.step(np.zeros(2)), np.zeros(2))
    with pytest.raises(ValueError, match="bias must be finite"):
        dep.set_bias(float("inf"))
    assert np.array_equal(dep.bias, np.zeros(2))


@pytest.mark.parametrize("broken, message", [
    (lambda s: s | {"C": [[0.0] * 3] * 2}, "shape"), (lambda s: s | {"Cd": [[0.0] * 3] * 2}, "shape"),
    (lambda s: s | {"xdots": s["xdots"] * 4}, "longer history"), (lambda s: s | {"xs": s["xs"] * 4}, "longer history"),
])
def test_a_state_of_another_controller_is_refused_and_changes_nothing(broken, message):
    dep = DEP(2, 2, kappa=1.0, tau=2.0)
    for x in ([0.0, 0.0], [1.0, 0.0], [1.0, 1.0]):
        dep.step(np.array(x))
    before = dep.state()
    with pytest.raises(ValueError, match=message):
        dep.restore(broken(dep.state()))
    assert dep.state() == before


def test_a_state_taken_before_the_first_step_restores_a_fresh_controller():
    fresh, restored = DEP(2, 2, kappa=1.0, tau=2.0), DEP(2, 2, kappa=1.0, tau=2.0)
    restored.restore(DEP(2, 2, kappa=1.0, tau=2.0).state())
    for x in ([0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.5, 0.2]):
        assert np.array_equal(fresh.step(np.array(x)), restored.step(np.array(x)))
    assert np.array_equal(fresh.C, restored.C)


def test_one_muscle_is_a_controller_and_none_is_refused():
    dep = DEP(1, 1, kappa=1.0, tau=2.0)
    assert dep.step(np.array([0.5])).shape == (1,)
    for sizes in ((0, 1), (1, 0), (0, 0)):
        with pytest.raises(ValueError):
            DEP(*sizes, kappa=1.0, tau=2.0)


def test_the_shortest_period_is_two_steps():
    """T = 2 (a delay of one step) is the smallest periodic controller; it is accepted and runs."""
    dep = DEP(2, 2, kappa=1.0, tau=2.0, period=2)
    for x in np.random.default_rng(4).normal(size=(6, 2)):
        assert np.all(np.isfinite(dep.step(x)))
