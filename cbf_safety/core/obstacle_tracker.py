"""The obstacle tracker, in place of the Vicon bridge of Fig. 11 (Section VII-A).

Validated mocap samples in; Savitzky-Golay position, velocity and acceleration estimates out.

Each tracked obstacle has its own causal :class:`SavitzkyGolayDifferentiator`. A sample is
rejected (and counted by reason) before it can reach the QP when it is not finite, lies
outside the workspace, jumps farther than a person can move in the time since the last
accepted sample, carries a stamp that does not advance (duplicate or backwards) or advances
by less than a quarter of the sample period (a re-sent frame: with two samples in the window
a 5 mm difference one microsecond apart would read as a 5 km/s velocity), or a stamp in the
future. An obstacle whose newest accepted sample is older than ``stale_timeout_s`` is
*stale*: it has no estimate, and after such a gap its filter restarts from fresh samples.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import fields_positive
from cbf_safety.core.savitzky_golay import KinematicEstimate, SavitzkyGolayDifferentiator

REJECTION_REASONS = ('non_finite', 'out_of_workspace', 'jump', 'stamp_not_increasing',
                     'stamp_too_close', 'stamp_in_future')
#: Smallest stamp interval accepted, as a fraction of ``period_s``.
MIN_INTERVAL_PERIODS = 0.25


@dataclass(frozen=True)
class ObstacleTrackerConfig:
    """Parameters of the tracker (the ``obstacle_tracker`` node's parameters).

    Attributes:
        window: Savitzky-Golay window, samples.
        polyorder: Savitzky-Golay polynomial order.
        period_s: nominal sample period of the mocap, s (100 Hz in the paper).
        stale_timeout_s: an obstacle without an accepted sample for this long is stale, s.
        max_speed: largest speed a tracked person or object can have, m/s (jump test).
        workspace_radius_m: samples farther than this from the world origin are rejected, m.
        max_future_s: a stamp later than "now" by more than this is rejected, s.
    """

    window: int = 13
    polyorder: int = 2
    period_s: float = 0.01
    stale_timeout_s: float = 0.2
    max_speed: float = 3.0
    workspace_radius_m: float = 5.0
    max_future_s: float = 0.05

    def __post_init__(self) -> None:
        if int(self.window) < 2 or not 0 <= int(self.polyorder) < int(self.window):
            raise ConfigError(f'need window >= 2 and 0 <= polyorder < window, got window='
                              f'{self.window}, polyorder={self.polyorder}')
        fields_positive(self, ('period_s', 'stale_timeout_s', 'max_speed',
                               'workspace_radius_m', 'max_future_s'))


class ObstacleTracker:
    """Tracks named obstacle points; see the module docstring for what it rejects."""

    def __init__(self, config: ObstacleTrackerConfig, names: list[str]) -> None:
        if not names or len(set(names)) != len(names):
            raise ConfigError(f'obstacle names must be unique and non-empty, got {names!r}')
        self.config = config
        self.names = list(names)
        self._filters = {name: self._new_filter() for name in names}
        self._last: dict[str, tuple[float, np.ndarray] | None] = {name: None for name in names}
        self._estimates: dict[str, KinematicEstimate | None] = {name: None for name in names}
        self.accepted = 0
        self.rejected: Counter[str] = Counter()

    def _new_filter(self) -> SavitzkyGolayDifferentiator:
        cfg = self.config
        return SavitzkyGolayDifferentiator(window=int(cfg.window), polyorder=int(cfg.polyorder),
                                           dim=3, period_s=cfg.period_s)

    @property
    def rejection_rate(self) -> float:
        """Fraction of all samples seen that were rejected."""
        total = self.accepted + sum(self.rejected.values())
        return sum(self.rejected.values()) / total if total else 0.0

    def add_sample(self, name: str, stamp_s: float, position: ArrayLike,
                   now_s: float | None = None) -> str | None:
        """Validate a sample and update the obstacle's estimate.

        Args:
            name: which obstacle.
            stamp_s: time the sample was taken, s.
            position: (3,) position in the world frame, m.
            now_s: current time, s; enables the future-stamp test.

        Returns:
            None when accepted, else the rejection reason (also counted).
        """
        if name not in self._filters:
            raise ConfigError(f'unknown obstacle {name!r}; tracked: {", ".join(self.names)}')
        reason = self._check(name, stamp_s, position, now_s)
        if reason is not None:
            self.rejected[reason] += 1
            return reason
        position = np.asarray(position, dtype=float)
        last = self._last[name]
        if last is not None and stamp_s - last[0] > self.config.stale_timeout_s:
            self._filters[name].reset()  # an old window would mix in a stale position
        self._estimates[name] = self._filters[name].update(stamp_s, position)
        self._last[name] = (float(stamp_s), position.copy())
        self.accepted += 1
        return None

    def _check(self, name: str, stamp_s: float, position: ArrayLike,
               now_s: float | None) -> str | None:
        cfg = self.config
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all() or not np.isfinite(stamp_s):
            return 'non_finite'
        if float(np.linalg.norm(p)) > cfg.workspace_radius_m:
            return 'out_of_workspace'
        if now_s is not None and stamp_s > now_s + cfg.max_future_s:
            return 'stamp_in_future'
        last = self._last[name]
        if last is None:
            return None
        elapsed = stamp_s - last[0]
        if elapsed <= 0.0:
            return 'stamp_not_increasing'
        if elapsed < MIN_INTERVAL_PERIODS * cfg.period_s:
            return 'stamp_too_close'
        # A jump is judged against the last accepted sample; after a stale gap anything goes.
        if elapsed <= cfg.stale_timeout_s:
            allowed = cfg.max_speed * elapsed + 0.01  # 1 cm for noise
            if float(np.linalg.norm(p - last[1])) > allowed:
                return 'jump'
        return None

    def estimate(self, name: str, now_s: float) -> KinematicEstimate | None:
        """Return the newest estimate of an obstacle, or None when it is stale or never seen."""
        last = self._last[name]
        if last is None or now_s - last[0] > self.config.stale_timeout_s:
            return None
        return self._estimates[name]

    def estimates(self, now_s: float) -> dict[str, KinematicEstimate | None]:
        """Return the newest estimate of every obstacle (None for stale ones)."""
        return {name: self.estimate(name, now_s) for name in self.names}
