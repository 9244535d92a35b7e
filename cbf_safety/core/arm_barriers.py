"""The barriers of the arm's filter, eq. (18): one protocol and the obstacle barrier.

:class:`~cbf_safety.core.arm_safety_filter.ArmSafetyFilter` stacks the rows of every
:class:`ArmBarrier` it has. Each returns :class:`~cbf_safety.core.barriers.BarrierRows` in
the filter's decision variable q̈ (n columns), ḣ = lf + lg·q̈, which become the rows
lg·q̈ ≥ −γh − lf of ḣ ≥ −γh; rows already violated (h < 0) are replaced in the relaxed QP by
their escape rows d̈ = escape_lf + escape_lg·q̈ ≥ ESCAPE_FACTOR·a_max, softened.

:class:`ObstacleBarrier` is the distance-velocity barrier h(d, ḋ) of eq. (17) of every
control point against every tracked obstacle point (the person), with the second-order
kinematics p̈ = J q̈ + J̇q̇ of eq. (16); it is always present in the filter, built from its
config. Lengths in m, velocities in m/s, accelerations in m/s².
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from cbf_safety.core.barriers import BarrierRows, DistanceVelocityBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import positive, shown

if TYPE_CHECKING:  # imported for the annotations only: arm_safety_filter imports this module
    from cbf_safety.core.arm_safety_filter import ArmSafetyFilterConfig, ObstacleSet
    from cbf_safety.core.robot_model import KinematicsSnapshot, RobotModel


@runtime_checkable
class ArmBarrier(Protocol):
    """What :class:`~cbf_safety.core.arm_safety_filter.ArmSafetyFilter` needs of a barrier.

    The filter calls :meth:`bind` once per configuration (at construction and on every
    ``configure``), :meth:`max_rows` to size its QP, and :meth:`rows` of the bound barrier
    every control cycle (the hot path: no allocation that could be done in :meth:`bind`).
    """

    @property
    def name(self) -> str:
        """Label of the barrier: the key of its h in ``ArmCommand.cell_barrier``."""

    def bind(self, robot: RobotModel, config: ArmSafetyFilterConfig) -> ArmBarrier:
        """Return the barrier ready for :meth:`rows` on this robot with this filter config.

        E.g. with the control points' radii and the filter's a_max filled in. Must not
        modify ``self``; raise :class:`~cbf_safety.core.errors.ConfigError` if unusable.
        """

    def max_rows(self, obstacle_count: int) -> int:
        """Return the most rows :meth:`rows` gives with that many obstacle points."""

    def rows(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet) -> BarrierRows:
        """Return the rows at this cycle's kinematics, in the input q̈ (n columns).

        Args:
            snapshot: the control points' positions (k, 3), Jacobians (k, 3, n) and J̇q̇
                (k, 3), at joint state (q, q̇): reused by the next cycle, so the rows must
                not keep references to its arrays.
            obstacles: the tracked obstacle points (a barrier may ignore them).

        Returns:
            h, lg, lf (ḣ = lf + lg·q̈); ``distance`` for reporting or None; and the escape
            rows (d̈ = escape_lf + escape_lg·q̈) where the barrier has a separating
            acceleration, else None (the relaxed QP then softens the row itself).
        """


def _point_radii(robot: RobotModel) -> np.ndarray:
    """Return the (k,) sphere radii of the robot's control points, m."""
    return np.array([p.radius for p in robot.control_points], dtype=float)


def _check_name(kind: str, name: Any) -> None:
    if not isinstance(name, str) or not name:
        raise ConfigError(f'{kind} barrier name must be a non-empty string, got {name!r}')


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class ObstacleBarrier:
    """Eq. (17) of every control point against every tracked obstacle point (the person).

    d is the surface distance of a control-point sphere to an obstacle sphere, the radii
    including the filter's safety margin; see
    :class:`~cbf_safety.core.barriers.DistanceVelocityBarrier` for d̈ and the escape rows.
    Row r = j·k + i for obstacle j and control point i. The per-pair radii are built once per
    obstacle count and cached.

    Attributes:
        a_max: braking deceleration of eq. (17), m/s².
        radii_m: (k,) per control point: its radius + the obstacle radius + the safety
            margin, m.
        name: label of the barrier.
    """

    a_max: float
    radii_m: np.ndarray
    name: str = 'obstacles'
    _cache: dict[int, DistanceVelocityBarrier] = field(
        default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        _check_name('obstacle', self.name)
        positive('a_max', self.a_max)
        radii = np.array(self.radii_m, dtype=float)
        if radii.ndim != 1 or not np.all(np.isfinite(radii)) or np.any(radii < 0.0):
            raise ConfigError(f'obstacle barrier radii_m must be one finite radius >= 0 per '
                              f'control point [m], got {shown(self.radii_m)}')
        object.__setattr__(self, 'radii_m', _frozen(radii))

    @classmethod
    def from_config(cls, robot: RobotModel, config: ArmSafetyFilterConfig) -> ObstacleBarrier:
        """Build the filter's obstacle barrier: radii = point + obstacle radius + margin."""
        return cls(config.a_max,
                   _point_radii(robot) + config.obstacle_radius + config.safety_margin)

    def bind(self, robot: RobotModel, config: ArmSafetyFilterConfig) -> ObstacleBarrier:
        """Return the barrier of :meth:`from_config`, with this barrier's name."""
        return replace(ObstacleBarrier.from_config(robot, config), name=self.name)

    def max_rows(self, obstacle_count: int) -> int:
        """Return k·N: one row per control point and obstacle point."""
        return self.radii_m.shape[0] * int(obstacle_count)

    def rows(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet) -> BarrierRows:
        """Return the eq. (17) rows of every control point/obstacle pair (row j·k + i)."""
        count = obstacles.count
        if not count:
            n = snapshot.jacobians.shape[2]
            return BarrierRows(np.zeros(0), np.zeros((0, n)), np.zeros(0), np.zeros(0),
                               np.zeros((0, n)), np.zeros(0))
        barrier = self._cache.get(count)
        if barrier is None:
            barrier = self._cache[count] = DistanceVelocityBarrier(
                self.a_max, np.tile(self.radii_m, count))
        return barrier.pair_rows(
            snapshot.positions, snapshot.jacobians @ snapshot.v, snapshot.jacobians,
            snapshot.jdot_qdot, np.asarray(obstacles.positions, dtype=float),
            np.asarray(obstacles.velocities, dtype=float),
            np.asarray(obstacles.accelerations, dtype=float))
