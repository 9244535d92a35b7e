"""Recorded obstacle messages of many inputs and points, as the offline loop consumes them.

A bag with a Vicon subject, a body tracker's PoseArray or MarkerArray (any mix of
:mod:`cbf_safety.core.obstacle_inputs`) becomes one :class:`ObstacleSamples`: the messages
in the order they were received (which input, stamp, receive time), each with its samples
(which point, stamp, position). The offline loop feeds them to the tracker as the node does
message by message; the report's distances use :meth:`ObstacleSamples.ground_truth`, each
point's recorded positions interpolated across its occluded frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_inputs import TRANSFORM, ObstacleInput

#: A point unseen for longer than this is absent in the ground truth (it left), s.
MAX_GAP_S = 0.5


@dataclass(frozen=True)
class ObstacleSamples:
    """Obstacle messages and their samples (SI; arrays sorted by receive time).

    Attributes:
        inputs: the inputs the messages came from.
        point_names: every point that has a sample (its tracker name).
        point_radii_m: (P,) each point's radius, m.
        message_input: (M,) index into ``inputs`` of each message.
        message_stamps_s: (M,) each message's stamp, s.
        message_log_s: (M,) when it was received, s.
        message_start: (M + 1,) message m's samples are ``message_start[m]:[m + 1]``.
        point: (N,) index into ``point_names`` of each sample.
        stamps_s: (N,) each sample's stamp, s.
        positions: (N, 3) m, world frame.
    """

    inputs: tuple[ObstacleInput, ...]
    point_names: tuple[str, ...]
    point_radii_m: np.ndarray
    message_input: np.ndarray
    message_stamps_s: np.ndarray
    message_log_s: np.ndarray
    message_start: np.ndarray
    point: np.ndarray
    stamps_s: np.ndarray
    positions: np.ndarray

    @staticmethod
    def single(name: str, stamps_s: np.ndarray, log_stamps_s: np.ndarray,
               positions: np.ndarray, radius_m: float = 0.0, topic: str = '') -> ObstacleSamples:
        """Return one TransformStamped point's samples, one message each (the paper's box)."""
        stamps = np.asarray(stamps_s, dtype=float)
        logs = np.asarray(log_stamps_s, dtype=float)
        order = np.argsort(logs, kind='stable')
        count = stamps.shape[0]
        return ObstacleSamples(
            (ObstacleInput(topic or f'/{name}', TRANSFORM, name, (radius_m,)),), (name,),
            np.array([float(radius_m)]), np.zeros(count, dtype=int), stamps[order],
            logs[order], np.arange(count + 1), np.zeros(count, dtype=int), stamps[order],
            np.asarray(positions, dtype=float).reshape(-1, 3)[order])

    @property
    def messages(self) -> int:
        """Number of messages M."""
        return int(self.message_input.shape[0])

    @property
    def first_s(self) -> float:
        """The earliest stamp (of a message or a sample), s."""
        return float(min(self.message_stamps_s.min(), self.stamps_s.min(initial=np.inf)))

    @property
    def last_s(self) -> float:
        """The latest stamp, s."""
        return float(max(self.message_stamps_s.max(), self.stamps_s.max(initial=-np.inf)))

    @property
    def duration_s(self) -> float:
        """Time from the first to the last stamp, s."""
        return self.last_s - self.first_s

    def check(self) -> None:
        """Raise ConfigError if there is too little to replay (under two samples)."""
        if self.stamps_s.shape[0] < 2:
            raise ConfigError('the recording needs at least two obstacle samples')

    def ground_truth(self, times_s: np.ndarray, max_gap_s: float = MAX_GAP_S) -> np.ndarray:
        """Return (c, P, 3) every point's recorded position at the times (NaN: absent).

        Linear interpolation between a point's samples across occluded frames; before its
        first sample, after its last and within a gap longer than ``max_gap_s`` the point is
        absent (NaN).
        """
        times = np.asarray(times_s, dtype=float)
        truth = np.full((times.shape[0], len(self.point_names), 3), np.nan)
        for j in range(len(self.point_names)):
            mine = self.point == j
            stamps, order = np.unique(self.stamps_s[mine], return_index=True)
            if stamps.size == 0:
                continue
            positions = self.positions[mine][order]
            inside = (times >= stamps[0]) & (times <= stamps[-1])
            after = np.clip(np.searchsorted(stamps, times, side='left'), 1,
                            max(stamps.size - 1, 1))
            if stamps.size > 1:
                gap = stamps[after] - stamps[after - 1]
                exact = np.isin(times, stamps)
                inside &= (gap <= max_gap_s) | exact
            for axis in range(3):
                truth[inside, j, axis] = np.interp(times[inside], stamps, positions[:, axis])
        return truth
