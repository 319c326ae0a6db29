"""Small numeric helpers for the control path, where every microsecond per cycle counts."""

from __future__ import annotations

import numpy as np

try:  # the bare ufunc: about 3x cheaper than np.clip's Python wrapper on an 11-element array
    from numpy._core.umath import clip
except ImportError:  # pragma: no cover - other numpy layouts
    clip = np.clip

__all__ = ["clip"]
