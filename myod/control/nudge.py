"""A signal superimposed on the controller's output y: what a meta-controller sends (the paper's perspective:
steer the self-organised arm toward a latent pattern "by just superimposing additional motor signals", as a
hand does in the handshake experiment).

Bounded like every tunable: at most ``nudge_max`` per muscle (larger values are clipped, not refused), changing
at most ``nudge_rate`` per second. Held by a lease: a client that stops sending (or dies) lets it decay to zero
at that rate once ``lease_s`` has passed. Only while RUNNING; what it becomes goes through the watchdog with the
rest of y (tension floor and ceiling, set-point rate). A request is a vector for the connected muscles, a
mapping of some of them, or a short pattern with its own clock (rows ``dt`` apart, played once from when it
arrives, its last row held until the lease ends).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEASE_MAX_S = 2.0  # a client must renew at least this often
PATTERN_MAX_ROWS = 1000
PATTERN_DT_MIN_S = 0.001


class NudgeError(ValueError):
    """A request that cannot be used; the message says why. Nothing changed."""


@dataclass(frozen=True)
class NudgeRequest:
    rows: np.ndarray  # (k, connected muscles): one row, or a pattern's rows
    dt_s: float  # a pattern's row spacing (0 for a single row)
    lease_s: float


def _finite(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise NudgeError(f"{what}: must be a finite number, got {value!r}")
    return float(value)


def _row(value: object, names: list[str], what: str) -> np.ndarray:
    """A vector for the connected muscles (``names``), or a mapping of some of them (the others 0)."""
    if isinstance(value, dict):
        unknown = [str(k) for k in value if k not in names]
        if unknown:
            raise NudgeError(f"{what}: unknown or disconnected muscle {', '.join(unknown)}; connected: {', '.join(names)}")
        row = np.zeros(len(names))
        for name, v in value.items():
            row[names.index(name)] = _finite(v, f"{what}.{name}")
        return row
    if isinstance(value, list) and len(value) == len(names):
        return np.array([_finite(v, f"{what}[{i}]") for i, v in enumerate(value)])
    raise NudgeError(f"{what}: expected a list of {len(names)} numbers (the connected muscles) or an object "
                     "{muscle: value}")


def parse_request(request: object, names: list[str]) -> NudgeRequest:
    """``{"y": [...] | {muscle: value}, "lease_s": 0.5}`` or ``{"pattern": {"dt": 0.02, "y": [row, ...]},
    "lease_s": ...}``; NudgeError naming the field otherwise."""
    if not isinstance(request, dict) or ("y" in request) == ("pattern" in request):
        raise NudgeError('expected {"y": [...] or {muscle: value}, "lease_s": S} or {"pattern": {"dt": S, "y": '
                         '[[...], ...]}, "lease_s": S}')
    unknown = set(request) - {"y", "pattern", "lease_s"}
    if unknown:
        raise NudgeError(f"{', '.join(sorted(unknown))}: unknown field; fields: y or pattern, lease_s")
    lease = _finite(request.get("lease_s", 0.5), "lease_s")
    if not 0 < lease <= LEASE_MAX_S:
        raise NudgeError(f"lease_s: {lease:g} is outside (0, {LEASE_MAX_S:g}]")
    if "y" in request:
        return NudgeRequest(_row(request["y"], names, "y")[None, :], 0.0, lease)
    pattern = request["pattern"]
    if not isinstance(pattern, dict) or set(pattern) != {"dt", "y"}:
        raise NudgeError('pattern: expected {"dt": S, "y": [[...], ...]}')
    dt = _finite(pattern["dt"], "pattern.dt")
    if dt < PATTERN_DT_MIN_S:
        raise NudgeError(f"pattern.dt: {dt:g} s is below {PATTERN_DT_MIN_S:g} s")
    rows = pattern["y"]
    if not isinstance(rows, list) or not 1 <= len(rows) <= PATTERN_MAX_ROWS:
        raise NudgeError(f"pattern.y: 1 to {PATTERN_MAX_ROWS} rows")
    return NudgeRequest(np.array([_row(r, names, f"pattern.y[{i}]") for i, r in enumerate(rows)]), dt, lease)


class Nudge:
    """The superimposed signal for the connected muscles, stepped once a cycle by the loop."""

    def __init__(self, n: int, period_s: float) -> None:
        self.period_s = period_s
        self.value = np.zeros(n)  # what is superimposed now
        self._request: NudgeRequest | None = None
        self._since_s = 0.0  # robot time the request came
        self.active = False  # a lease is held or the signal is still decaying

    def set(self, request: NudgeRequest, now: float) -> None:
        self._request, self._since_s, self.active = request, now, True

    def target(self, now: float) -> np.ndarray:
        """What the client asks for at ``now``: its row (a pattern's row of the moment), 0 once the lease ran out."""
        r = self._request
        if r is None or now - self._since_s > r.lease_s:
            return np.zeros_like(self.value)
        row = min(len(r.rows) - 1, int((now - self._since_s) / r.dt_s)) if r.dt_s else 0
        return r.rows[row]

    def step(self, now: float, limit: float, rate_per_s: float) -> np.ndarray:
        """The signal this cycle: toward the clipped target, at most ``rate_per_s`` x the period a cycle."""
        wanted = np.clip(self.target(now), -limit, limit)
        step = rate_per_s * self.period_s
        self.value = np.clip(self.value + np.clip(wanted - self.value, -step, step), -limit, limit)
        if self._request is not None and now - self._since_s > self._request.lease_s:
            self._request = None
        self.active = self._request is not None or bool(np.any(self.value != 0.0))
        return self.value

    def clear(self) -> None:
        """Leaving RUNNING: nothing is superimposed any more, and nothing comes back on resume."""
        self.value[:] = 0.0
        self._request, self.active = None, False
