"""A joint-space nominal for the filter: a streamed joint target turned into q̈_des.

MoveIt Servo, a trajectory controller or a teleoperation node streams joint targets
(positions, optionally velocities and accelerations). :class:`JointTargetTracker` turns the
newest one into the desired joint acceleration with a PD law,

    q̈_des = K_p (q_t − q) + K_d (q̇_t − q̇) + q̈_t,

which :meth:`ArmSafetyFilter.step_joint <cbf_safety.core.arm_safety_filter.ArmSafetyFilter.
step_joint>` filters with the cost ‖q̈ − q̈_des‖² (eq. (18) with J = I) under the same
barriers and joint limits as the task-space nominal. Angles in rad, velocities in rad/s,
accelerations in rad/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import BadInputError, ConfigError
from cbf_safety.core.validation import shown

if TYPE_CHECKING:  # the annotation only: no Pinocchio import for this module
    from cbf_safety.core.robot_model import RobotModel


def _gain(name: str, value: float | ArrayLike) -> float | np.ndarray:
    """Return a gain as a float or a read-only 1-D array, every entry finite and > 0."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{name} must be a number or one per joint, got {value!r}') from exc
    if array.ndim > 1 or array.size == 0 or not np.all(np.isfinite(array)) or np.any(
            array <= 0.0):
        raise ConfigError(f'{name} must be finite and > 0 (a scalar or one per joint), got '
                          f'{shown(value)}')
    if array.ndim == 0:
        return float(array)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class JointTargetTrackerConfig:
    """Gains of the PD law of :class:`JointTargetTracker` (scalars or one per joint).

    The defaults, K_d = 2√K_p, are critically damped: without limits the error decays as
    (1 + t/τ)e^(−t/τ) with τ = 1/√K_p = 0.2 s.

    Attributes:
        stiffness: K_p, 1/s².
        damping: K_d, 1/s.
    """

    stiffness: float | np.ndarray = 25.0
    damping: float | np.ndarray = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'stiffness', _gain('stiffness', self.stiffness))
        object.__setattr__(self, 'damping', _gain('damping', self.damping))


class JointTargetTracker:
    """PD law from the newest streamed joint target to the nominal q̈_des of ``step_joint``.

    Before the first target, and after :meth:`clear`, the law only damps: q̈_des = −K_d q̇
    (the filter then brings the arm to rest). A target outside the position limits given
    here is clipped to them.

    Args:
        n: number of joints.
        config: the gains.
        position_lower: (n,) lower joint limits the target is clipped to, rad; None: none.
        position_upper: (n,) upper joint limits, rad; None: none.
    """

    def __init__(self, n: int, config: JointTargetTrackerConfig | None = None,
                 position_lower: ArrayLike | None = None,
                 position_upper: ArrayLike | None = None) -> None:
        if int(n) < 1:
            raise ConfigError(f'a joint target needs n >= 1 joints, got {n!r}')
        self.n = int(n)
        self.config = config or JointTargetTrackerConfig()
        for name in ('stiffness', 'damping'):
            gain = getattr(self.config, name)
            if isinstance(gain, np.ndarray) and gain.shape != (self.n,):
                raise ConfigError(f'{name} needs one value or {self.n} (one per joint), '
                                  f'got {gain.size}')
        self._lower = self._limit('position_lower', position_lower, -math.inf)
        self._upper = self._limit('position_upper', position_upper, math.inf)
        if np.any(self._lower > self._upper):
            raise ConfigError(f'position_lower must be <= position_upper, got '
                              f'{shown(self._lower)} and {shown(self._upper)}')
        self._target: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def for_robot(cls, robot: RobotModel, config: JointTargetTrackerConfig | None = None
                  ) -> JointTargetTracker:
        """Return a tracker for a robot model, clipping targets to its URDF position limits."""
        return cls(robot.n, config, robot.position_lower, robot.position_upper)

    def _limit(self, name: str, value: ArrayLike | None, default: float) -> np.ndarray:
        if value is None:
            return np.full(self.n, default)
        array = np.array(value, dtype=float).reshape(-1)
        if array.shape != (self.n,) or np.any(np.isnan(array)):
            raise ConfigError(f'{name} must be {self.n} numbers (rad), got {shown(value)}')
        return array

    def _vector(self, name: str, value: ArrayLike) -> np.ndarray:
        array = np.array(value, dtype=float).reshape(-1)
        if array.shape != (self.n,) or not np.all(np.isfinite(array)):
            raise BadInputError(f'joint target {name} must be {self.n} finite numbers, got '
                                f'{shown(value)}')
        return array

    def set_target(self, positions: ArrayLike, velocities: ArrayLike | None = None,
                   accelerations: ArrayLike | None = None) -> None:
        """Take a new target (the newest streamed one replaces the previous).

        Args:
            positions: (n,) target joint positions q_t, rad (clipped to the limits).
            velocities: (n,) target joint velocities q̇_t, rad/s; None: zero.
            accelerations: (n,) feed-forward q̈_t, rad/s²; None: zero.

        Raises:
            BadInputError: a value of the wrong size or not finite (the old target is kept).
        """
        q_t = np.clip(self._vector('positions', positions), self._lower, self._upper)
        v_t = np.zeros(self.n) if velocities is None else self._vector('velocities', velocities)
        a_t = (np.zeros(self.n) if accelerations is None
               else self._vector('accelerations', accelerations))
        self._target = (q_t, v_t, a_t)

    def clear(self) -> None:
        """Drop the target (e.g. the stream stopped): the law then only damps."""
        self._target = None

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The current target as copies of (positions, velocities, accelerations), or None."""
        if self._target is None:
            return None
        return tuple(x.copy() for x in self._target)  # type: ignore[return-value]

    def acceleration(self, q: ArrayLike, v: ArrayLike) -> np.ndarray:
        """Return q̈_des = K_p (q_t − q) + K_d (q̇_t − q̇) + q̈_t at the joint state (q, q̇).

        Args:
            q: (n,) joint positions, rad (e.g. the planning state given to ``step_joint``).
            v: (n,) joint velocities, rad/s.
        """
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        cfg = self.config
        if self._target is None:
            return -cfg.damping * v
        q_t, v_t, a_t = self._target
        return cfg.stiffness * (q_t - q) + cfg.damping * (v_t - v) + a_t
