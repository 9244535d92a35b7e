"""The obstacle points a tracker reports, and what each point's name says about it.

One :class:`ObstacleStates` is what ``/obstacle/state`` and ``/predicted/obstacle_state``
carry (``trajectory_msgs/MultiDOFJointTrajectory``, slot k of ``points[0]`` for point k) and
what :class:`~cbf_safety.core.obstacle_tracker.ObstacleTracker` reports offline: every point
the safety filter must keep clear of, with its position, velocity and acceleration at one
stamp.

A point's name is the tracked obstacle's name (``box``), or that name with a suffix when the
point is *not* a confirmed estimate:

- ``box#unconfirmed``: a plausible position whose motion is not known yet: samples that
  failed the jump test and are not (yet) confirmed by a consistent stream, or a track
  restarted after a gap with too few samples for a velocity. Its velocity says little.
- ``box#conflict``: a position from a second, mutually inconsistent stream on the same
  input (two mocap systems, a bag left playing, a spoofer), or the input has several
  publishers.

The safety filter keeps clear of every point and, while any point is not confirmed, does not
trust the QP's optimum at task speed (see :mod:`cbf_safety.core.supervisor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNCONFIRMED = 'unconfirmed'
CONFLICT = 'conflict'
CONFIRMED = 'confirmed'
SUFFIX_SEPARATOR = '#'


def point_name(obstacle: str, status: str = CONFIRMED) -> str:
    """Return the reported name of a point of ``obstacle`` with that status."""
    return obstacle if status == CONFIRMED else f'{obstacle}{SUFFIX_SEPARATOR}{status}'


def point_status(name: str) -> tuple[str, str]:
    """Split a reported point name into (obstacle name, status).

    A suffix other than the known ones counts as unconfirmed: a point nobody vouches for.
    """
    obstacle, separator, suffix = name.partition(SUFFIX_SEPARATOR)
    if not separator:
        return obstacle, CONFIRMED
    return obstacle, suffix if suffix in (UNCONFIRMED, CONFLICT) else UNCONFIRMED


@dataclass(frozen=True)
class ObstacleStates:
    """Obstacle points at one stamp (SI, world frame).

    Attributes:
        stamp_s: time the estimates refer to, s.
        names: point names (see the module docstring for suffixes).
        positions: (k, 3) m.
        velocities: (k, 3) m/s.
        accelerations: (k, 3) m/s².
        measured_s: for a prediction, the stamp of the estimate it was extrapolated from
            (the motion-capture sample's time), s; None when these are the estimates
            themselves (``stamp_s`` is then that time). A prediction stamped now + τ says
            nothing of how old its data are: the supervisor judges this stamp.
        radii: (k,) each point's sphere radius, m (a torso, a hand: the tracker's input
            radii); None: the safety filter's ``obstacle_radius`` for every point. The
            filter keeps at least its ``obstacle_radius`` for any point.
    """

    stamp_s: float
    names: list[str]
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    measured_s: float | None = None
    radii: np.ndarray | None = None

    @property
    def source_stamp_s(self) -> float:
        """Stamp of the measurement behind these points, s (``measured_s`` or ``stamp_s``)."""
        return self.stamp_s if self.measured_s is None else self.measured_s

    def statuses(self) -> list[str]:
        """Status of each point (confirmed, unconfirmed or conflict)."""
        return [point_status(name)[1] for name in self.names]
