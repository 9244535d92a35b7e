"""What the markers of ``/safety_filter/markers`` share, live and in a replay's result bag.

The colour of a barrier value h of eq. (17) (red at h ≤ 0, green from :data:`H_GREEN_M`)
and the orientation of a capsule's cylinder (RViz draws a cylinder along its +z axis).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

H_GREEN_M = 0.3
"""h (m) from which a control point or capsule is drawn fully green."""


def barrier_rgba(h: float, alpha: float = 0.6) -> tuple[float, float, float, float]:
    """(r, g, b, a): red at h ≤ 0 to green at h ≥ :data:`H_GREEN_M`; grey for a non-finite h."""
    if not math.isfinite(h):
        return (0.5, 0.5, 0.5, alpha)
    green = min(max(h / H_GREEN_M, 0.0), 1.0)
    return (1.0 - green, green, 0.0, alpha)


def z_to(direction: ArrayLike) -> tuple[float, float, float, float]:
    """Return the unit quaternion (x, y, z, w) that turns +z onto ``direction`` (3,), ≠ 0.

    Half-way between +z and the direction: (z × d, 1 + z·d) normalised; for d = −z (no
    half-way vector) a half turn about x.
    """
    d = np.asarray(direction, dtype=float)
    d = d / math.sqrt(float(d @ d))
    w = 1.0 + float(d[2])
    if w < 1e-9:
        return 1.0, 0.0, 0.0, 0.0
    x, y = -float(d[1]), float(d[0])
    norm = math.sqrt(x * x + y * y + w * w)
    return x / norm, y / norm, 0.0, w / norm
