"""Small numeric helpers for the control path, where every microsecond per cycle counts."""

from __future__ import annotations

import numpy as np

try:  # the bare ufunc: about 3x cheaper than np.clip's Python wrapper on an 11-element array
    from numpy._core.umath import clip
except ImportError:  # pragma: no cover - other numpy layouts
    clip = np.clip

__all__ = ["clip", "p50_p99_ms"]


def p50_p99_ms(seconds) -> list[float] | None:  # noqa: ANN001 - any sequence of floats
    """The median and 99th percentile of durations in seconds, in ms to the microsecond (health reports);
    None for none."""
    return [round(1e3 * float(np.percentile(seconds, q)), 3) for q in (50, 99)] if len(seconds) else None
