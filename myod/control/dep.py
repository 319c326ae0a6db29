"""DEP, the differential extrinsic plasticity controller of Der & Martius.

A fixed function of the recent sensor history, no goal, no training. Pure numpy, no I/O: the controller
never knows where x came from (docs/controller.md). One step is

    xdot_t = x_t - x_{t-1}                                   (zero on the first step)
    C     += (M xdot_t xdot_{t-theta}^T / (|xdot_{t-theta}|^2 + r) - C) / tau   (once xdot_{t-theta} exists)
    Cn_i   = kappa C_i / (|C_i| + lam)                        (row normalisation)
    y_t    = tanh(Cn x_t + bias)

With the periodicity term enabled (period T steps) a second matrix Cd is built the same way from the
history shifted by T/2 and with model -M, and y_t = tanh(Cn x_t + Cdn x_{t-T/2} + bias): in a periodic
regime x_t = -x_{t-T/2}, so both terms push the same way.

``soft_start`` (steps, default 0: off) lets the output gain grow linearly from 0 to 1 over the first steps
after a start or reset: C's first directions are learnt from the start-up transient (all sensors moving
together as the arm settles), and at full gain that common mode makes every muscle pull at once. This is
an addition for the robot's sake, not part of the paper's equations.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


class DEP:
    """The controller state (C, the short sensor history) and one ``step`` per control cycle."""

    def __init__(
        self,
        n_sensors: int,
        n_motors: int,
        *,
        kappa: float,
        tau: float,
        theta: int = 1,
        r: float = 1e-3,
        lam: float = 1e-6,
        bias: np.ndarray | float | None = None,
        M: np.ndarray | None = None,
        period: int | None = None,
        soft_start: int = 0,
    ) -> None:
        if int(n_sensors) < 1 or int(n_motors) < 1:
            raise ValueError(f"need at least one sensor and one motor, got {n_sensors} and {n_motors}")
        self.n_sensors, self.n_motors = int(n_sensors), int(n_motors)
        self.kappa = kappa
        self.tau = tau
        if int(theta) != theta or theta < 1:
            raise ValueError(f"theta must be an integer >= 1 (steps), got {theta!r}")
        self.theta = int(theta)
        self.r = _positive("r", r)
        self.lam = _positive("lam", lam)
        self.M = self._matrix("M", np.eye(self.n_motors, self.n_sensors) if M is None else M)
        self._M_is_identity = bool(np.array_equal(self.M, np.eye(self.n_motors, self.n_sensors))
                                   and self.n_motors == self.n_sensors)
        bias = np.zeros(self.n_motors) if bias is None else np.broadcast_to(np.asarray(bias, float), (self.n_motors,))
        if not np.all(np.isfinite(bias)):
            raise ValueError("bias must be finite")
        self.bias = np.array(bias, dtype=float)
        self._has_bias = bool(np.any(self.bias))
        self._buf = np.empty((self.n_motors, self.n_sensors))  # scratch, reused every step
        self._ones = np.ones(self.n_sensors)
        if period is not None and (int(period) != period or period < 2 or period % 2):
            raise ValueError(f"period must be an even number of steps >= 2, got {period!r}")
        self.period = None if period is None else int(period)
        if int(soft_start) != soft_start or soft_start < 0:
            raise ValueError(f"soft_start must be a whole number of steps >= 0, got {soft_start!r}")
        self.soft_start = int(soft_start)
        self.reset()

    def _matrix(self, name: str, value: np.ndarray) -> np.ndarray:
        value = np.array(value, dtype=float)
        if value.shape != (self.n_motors, self.n_sensors):
            raise ValueError(f"{name} must have shape {(self.n_motors, self.n_sensors)}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be finite")
        return value

    # Character parameters: may change between steps (live tuning), never to an invalid value.
    @property
    def kappa(self) -> float:
        return self._kappa

    @kappa.setter
    def kappa(self, value: float) -> None:
        self._kappa = _positive("kappa", value)

    @property
    def tau(self) -> float:
        return self._tau

    @tau.setter
    def tau(self, value: float) -> None:
        value = _positive("tau", value)
        if value < 1:
            raise ValueError(f"tau must be >= 1 (steps), got {value!r}")
        self._tau = value

    def set_bias(self, bias: float) -> None:
        if not math.isfinite(float(bias)):
            raise ValueError("bias must be finite")
        self.bias = np.full(self.n_motors, float(bias))
        self._has_bias = bool(bias)

    def reset(self) -> None:
        """Forget everything: C (and Cd) back to zero, history cleared."""
        self.C = np.zeros((self.n_motors, self.n_sensors))
        self.Cd = np.zeros_like(self.C)
        self.t = 0
        self._x_prev: np.ndarray | None = None
        half = 0 if self.period is None else self.period // 2
        # xdot_t .. xdot_{t-half-theta} and x_t .. x_{t-half}, newest at the right.
        self._xdots: deque[np.ndarray] = deque(maxlen=half + self.theta + 1)
        self._xs: deque[np.ndarray] = deque(maxlen=half + 1)

    def state(self) -> dict:
        """C, Cd and the sensor history, JSON-ready and exact: ``restore`` continues bit for bit."""
        return {"t": self.t, "C": self.C.tolist(), "Cd": self.Cd.tolist(),
                "x_prev": None if self._x_prev is None else self._x_prev.tolist(),
                "xdots": [v.tolist() for v in self._xdots], "xs": [v.tolist() for v in self._xs]}

    def restore(self, state: dict) -> None:
        """Continue from a ``state()`` (of a controller with the same sizes, theta and period)."""
        C, Cd = np.array(state["C"], dtype=float), np.array(state["Cd"], dtype=float)
        if C.shape != self.C.shape or Cd.shape != self.C.shape:
            raise ValueError(f"controller state for C of shape {C.shape}, this controller has {self.C.shape}")
        if len(state["xdots"]) > self._xdots.maxlen or len(state["xs"]) > self._xs.maxlen:
            raise ValueError("controller state has a longer history than this controller keeps "
                             "(another theta or periodicity)")
        self.reset()
        self.C, self.Cd, self.t = C, Cd, int(state["t"])
        self._x_prev = None if state["x_prev"] is None else np.array(state["x_prev"], dtype=float)
        self._xdots.extend(np.array(v, dtype=float) for v in state["xdots"])
        self._xs.extend(np.array(v, dtype=float) for v in state["xs"])

    def normalised(self, C: np.ndarray | None = None, kappa: float | None = None) -> np.ndarray:
        """Row-normalised matrix kappa * C_i / (|C_i| + lam), the one actually used (``C``, ``kappa``: a
        copy taken earlier, for telemetry built on another thread)."""
        C = self.C if C is None else C
        kappa = self._kappa if kappa is None else kappa
        return C * (kappa / (np.sqrt((C * C).sum(axis=1)) + self.lam))[:, None]

    def _learn(self, C: np.ndarray, model_xdot: np.ndarray, xdot_delayed: np.ndarray) -> None:
        """C += (model_xdot xdot_delayed^T / (|xdot_delayed|^2 + r) - C) / tau, in place."""
        rate = 1.0 / self._tau
        C *= 1.0 - rate
        scaled = xdot_delayed * (rate / (float(xdot_delayed @ xdot_delayed) + self.r))
        C += np.multiply(model_xdot[:, None], scaled, out=self._buf)

    def _apply(self, C: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Cn @ x without building Cn: (C @ x)_i * kappa / (|C_i| + lam)."""
        row_norms = np.sqrt(np.square(C, out=self._buf) @ self._ones)
        row_norms += self.lam
        out = C @ x
        out /= row_norms
        out *= self._kappa if self.t >= self.soft_start else self._kappa * (self.t + 1) / self.soft_start
        return out

    def step(self, x: np.ndarray) -> np.ndarray:
        """Take sensor vector x_t, learn, and return the motor vector y_t in (-1, 1)."""
        x = np.array(x, dtype=float)  # a private copy: the history must not change under us
        if x.shape != (self.n_sensors,):
            raise ValueError(f"x must have shape ({self.n_sensors},), got {x.shape}")
        if not math.isfinite(x @ x):
            raise ValueError(f"x must be finite, got {x}")
        xdot = np.zeros_like(x) if self._x_prev is None else x - self._x_prev
        self._x_prev = x
        self._xdots.append(xdot)
        self._xs.append(x)
        # xdot_{t-theta} exists when t - theta >= 1 (xdot_0 is a placeholder, not a velocity).
        if self.t - self.theta >= 1:
            self._learn(self.C, self._model(xdot), self._xdots[-1 - self.theta])
        pre = self._apply(self.C, x)
        if self._has_bias:
            pre += self.bias
        if self.period is not None:
            half = self.period // 2
            if self.t - half - self.theta >= 1:
                self._learn(self.Cd, -self._model(self._xdots[-1 - half]), self._xdots[-1 - half - self.theta])
            if self.t - half >= 0:
                pre += self._apply(self.Cd, self._xs[-1 - half])
        self.t += 1
        return np.tanh(pre, out=pre)

    def _model(self, xdot: np.ndarray) -> np.ndarray:
        return xdot if self._M_is_identity else self.M @ xdot
