"""The one summary of a series the reports use: median, 99th percentile and maximum."""

from __future__ import annotations

from typing import Iterable

import numpy as np


def spread(values: Iterable[float], prefix: str = '', unit: str = '', scale: float = 1.0
           ) -> dict[str, float | None]:
    """Return the median, p99 and max of the finite ``values`` × ``scale``.

    Keys are ``f'{prefix}median'``, ``p99``, ``max``, each followed by ``_{unit}`` when a unit
    is given (``spread(times_s, unit='us', scale=1e6)`` gives ``median_us`` ...). Without a
    finite value every entry is None (JSON null), never NaN.
    """
    array = np.asarray(list(values), dtype=float) * scale
    array = array[np.isfinite(array)]
    suffix = f'_{unit}' if unit else ''
    keys = [f'{prefix}{stat}{suffix}' for stat in ('median', 'p99', 'max')]
    if array.size == 0:
        return dict.fromkeys(keys)
    return dict(zip(keys, (float(np.median(array)), float(np.percentile(array, 99)),
                           float(array.max()))))
