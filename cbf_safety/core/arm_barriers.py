"""The barriers of the arm's filter, eq. (18): one protocol, the obstacle barrier, the cell.

:class:`~cbf_safety.core.arm_safety_filter.ArmSafetyFilter` stacks the rows of every
:class:`ArmBarrier` it has. Each returns :class:`~cbf_safety.core.barriers.BarrierRows` in
the filter's decision variable q̈ (n columns), ḣ = lf + lg·q̈, which become the rows
lg·q̈ ≥ −γh − lf of ḣ ≥ −γh; rows already violated (h < 0) are replaced in the relaxed QP by
their escape rows d̈ = escape_lf + escape_lg·q̈ ≥ ESCAPE_FACTOR·a_max, softened.

Three implementations, all on the distance-velocity barrier h(d, ḋ) of eq. (17) with the
second-order kinematics p̈ = J q̈ + J̇q̇ of eq. (16) of every control point:

- :class:`ObstacleBarrier`: every control point against every tracked obstacle point (the
  person); always present in the filter, built from its config.
- :class:`PlaneBarrier`: every control point against a plane (a table, a wall).
- :class:`BoxBarrier`: every control point against a keep-out box.

Any other distance can join through :func:`distance_velocity_rows`, which turns d, ḋ and
the affine form of d̈ into the rows of eq. (17). Lengths in m, velocities in m/s,
accelerations in m/s² (rad, rad/s, rad/s² for the joints).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.barriers import BarrierRows, DistanceVelocityBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import finite_vector, nonnegative, positive, shown

if TYPE_CHECKING:  # imported for the annotations only: arm_safety_filter imports this module
    from cbf_safety.core.arm_safety_filter import ArmSafetyFilterConfig, ObstacleSet
    from cbf_safety.core.robot_model import KinematicsSnapshot, RobotModel

# Below this distance (m) from a shape's surface a point counts as on it: the direction is
# then the nearest face's normal (as inside), not the ill-defined offset to the surface.
_ON_SURFACE_M = 1e-9
# Tolerance of a rotation matrix's orthonormality, ‖RᵀR − I‖ (max entry).
_ROTATION_TOL = 1e-6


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

        E.g. with the control points' radii and the filter's a_max filled in; a barrier
        that needs neither returns ``self``. Must not modify ``self``; raise
        :class:`~cbf_safety.core.errors.ConfigError` if unusable.
        """

    def max_rows(self, obstacle_count: int) -> int:
        """Return the most rows :meth:`rows` gives with that many obstacle points.

        The filter allocates its QP for that many rows once; more rows grow it (once).
        """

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
            acceleration d̈ (m/s²), else None. For a row with h < 0 the relaxed QP softens
            d̈ ≥ ESCAPE_FACTOR·a_max, or, without escape rows, the row itself.
        """


def distance_velocity_rows(d: np.ndarray, d_dot: np.ndarray, d_ddot_gain: np.ndarray,
                           d_ddot_drift: np.ndarray, a_max: float) -> BarrierRows:
    """Return the rows of eq. (17), h(d, ḋ) = d − ḋ²/(2 a_max) if ḋ ≤ 0 else d, for k distances.

    With d̈ = d_ddot_drift + d_ddot_gain·q̈: ḣ = ḋ − (ḋ/a_max) d̈ while approaching (ḋ ≤ 0),
    else ḣ = ḋ (h is C¹ across ḋ = 0). The rows carry d̈ as their escape rows.

    Args:
        d: (k,) distances, m (negative: violated).
        d_dot: (k,) their rates ḋ, m/s.
        d_ddot_gain: (k, n) ∂d̈/∂q̈.
        d_ddot_drift: (k,) d̈ at q̈ = 0, m/s².
        a_max: the braking deceleration of eq. (17), m/s².
    """
    closing = np.minimum(d_dot, 0.0)
    scale = closing * (-1.0 / a_max)
    h = d + 0.5 * closing * scale
    lf = d_dot + scale * d_ddot_drift
    lg = scale[:, None] * d_ddot_gain
    return BarrierRows(h, lg, lf, d, escape_lg=d_ddot_gain, escape_lf=d_ddot_drift)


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
    including the filter's safety margin. An obstacle point with its own radius
    (``ObstacleSet.radii``: a torso, a hand) counts with the larger of that radius and
    ``obstacle_radius_m``, the config's, which is thus a floor; see
    :class:`~cbf_safety.core.barriers.DistanceVelocityBarrier` for d̈ and the escape rows.
    Row r = j·k + i for obstacle j and control point i. The per-pair radii are built once per
    obstacle count and cached.

    Attributes:
        a_max: braking deceleration of eq. (17), m/s².
        radii_m: (k,) per control point: its radius + the obstacle radius + the safety
            margin, m.
        name: label of the barrier.
        obstacle_radius_m: the obstacle radius included in ``radii_m``, m: a point with a
            larger radius of its own adds the difference.
    """

    a_max: float
    radii_m: np.ndarray
    name: str = 'obstacles'
    obstacle_radius_m: float = 0.0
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
                   _point_radii(robot) + config.obstacle_radius + config.safety_margin,
                   obstacle_radius_m=float(config.obstacle_radius))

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
            snapshot.positions, snapshot.point_velocities(), snapshot.jacobians,
            snapshot.jdot_qdot, np.asarray(obstacles.positions, dtype=float),
            np.asarray(obstacles.velocities, dtype=float),
            np.asarray(obstacles.accelerations, dtype=float),
            self.extra_radii(obstacles))

    def extra_radii(self, obstacles: ObstacleSet) -> np.ndarray | None:
        """Return (N,) how much each point's own radius exceeds ``obstacle_radius_m``, m.

        None when the points carry no radii (or none exceeds it): ``radii_m`` says all.
        """
        radii = obstacles.radii
        if radii is None:
            return None
        extra = np.asarray(radii, dtype=float) - self.obstacle_radius_m
        return np.maximum(extra, 0.0) if np.logical_or.reduce(extra > 0.0, None) else None


class _CellBarrier:
    """What the plane and the box share: control-point radii, margin, a_max, eq. (17).

    Subclasses are frozen dataclasses with the fields ``name``, ``margin_m``, ``radius_m``
    and ``a_max`` and a :meth:`distance_rates`.
    """

    name: str
    margin_m: float | None
    radius_m: np.ndarray | None
    a_max: float | None

    def _check_common(self, kind: str) -> None:
        """Validate name, margin, radii and a_max; keep the total radii in ``_clearance``."""
        _check_name(kind, self.name)
        what = f'{kind} barrier {self.name!r}'
        if self.margin_m is not None:
            object.__setattr__(self, 'margin_m', nonnegative(f'{what}: margin_m',
                                                             self.margin_m))
        if self.a_max is not None:
            object.__setattr__(self, 'a_max', positive(f'{what}: a_max', self.a_max))
        clearance = None
        if self.radius_m is not None:
            radius = np.array(self.radius_m, dtype=float)
            if radius.ndim != 1 or not np.all(np.isfinite(radius)) or np.any(radius < 0.0):
                raise ConfigError(f'{what}: radius_m must be one finite radius >= 0 per '
                                  f'control point [m], got {shown(self.radius_m)}')
            object.__setattr__(self, 'radius_m', _frozen(radius))
            clearance = _frozen(radius + (self.margin_m or 0.0))
        object.__setattr__(self, '_clearance', clearance)

    def bind(self, robot: RobotModel, config: ArmSafetyFilterConfig) -> Any:
        """Return a copy with the robot's control-point radii and the filter's a_max.

        ``margin_m`` is kept if given, else it becomes the filter's ``safety_margin``.
        """
        margin = config.safety_margin if self.margin_m is None else self.margin_m
        return replace(self, radius_m=_point_radii(robot), a_max=config.a_max,  # type: ignore
                       margin_m=margin)

    def _bound(self) -> np.ndarray:
        """Return the (k,) radii + margin; raise ConfigError before :meth:`bind`."""
        clearance = getattr(self, '_clearance')
        if clearance is None or self.a_max is None:
            raise ConfigError(f'barrier {self.name!r} needs radius_m and a_max: give them, '
                              f'or pass it to an ArmSafetyFilter (which binds it)')
        return clearance

    def max_rows(self, obstacle_count: int) -> int:
        """Return k: one row per control point, whatever the obstacles."""
        return int(self._bound().shape[0])

    def distance_rates(self, snapshot: KinematicsSnapshot
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return d (k,) m, ḋ (k,) m/s, ∂d̈/∂q̈ (k, n) and d̈ at q̈ = 0 (k,) m/s²."""
        raise NotImplementedError

    def rows(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet | None = None
             ) -> BarrierRows:
        """Return the eq. (17) rows of every control point (the obstacles are ignored)."""
        d, d_dot, gain, drift = self.distance_rates(snapshot)
        return distance_velocity_rows(d, d_dot, gain, drift, self.a_max)  # type: ignore


@dataclass(frozen=True, eq=False)
class PlaneBarrier(_CellBarrier):
    """Eq. (17) of every control point against a plane: a table top or a wall.

    The safe side is the one the normal n points to. For a control point p with radius r
    (plus the margin), with eq. (16):

        d = n·(p − p0) − r,   ḋ = n·J q̇,   d̈ = n·(J q̈ + J̇q̇),

    and h(d, ḋ) = d − ḋ²/(2 a_max) while approaching (ḋ ≤ 0), else d. A point on the wrong
    side has d < 0, h < 0; its escape row accelerates it along n.

    Attributes:
        point: (3,) a point p0 on the plane, world frame, m.
        normal: (3,) the plane's normal toward the safe side (normalised here).
        name: label of the barrier (its key in ``ArmCommand.cell_barrier``).
        margin_m: clearance added to the radii, m; None: the filter's ``safety_margin``
            (0 when used without a filter).
        radius_m: (k,) control-point radii, m; None until bound to a filter (which fills
            them in from the robot); give them to use :meth:`rows` without a filter.
        a_max: braking deceleration of eq. (17), m/s²; None until bound (the filter's).
    """

    point: ArrayLike
    normal: ArrayLike
    name: str = 'plane'
    margin_m: float | None = None
    radius_m: ArrayLike | None = None
    a_max: float | None = None

    def __post_init__(self) -> None:
        _check_name('plane', self.name)
        what = f'plane barrier {self.name!r}'
        point = finite_vector(f'{what}: point', self.point, 3, 'x, y, z in m')
        normal = finite_vector(f'{what}: normal', self.normal, 3, 'a direction')
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            raise ConfigError(f'{what}: normal must not be zero, got {shown(self.normal)}')
        normal = _frozen(normal / norm)
        object.__setattr__(self, 'point', _frozen(point.copy()))
        object.__setattr__(self, 'normal', normal)
        self._check_common('plane')
        # d = n·p − (n·p0 + r): the constant part once, not per cycle.
        clearance = getattr(self, '_clearance')
        object.__setattr__(self, '_offset', None if clearance is None
                           else _frozen(clearance + float(normal @ point)))

    def distance_rates(self, snapshot: KinematicsSnapshot
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return d = n·(p − p0) − r, ḋ, ∂d̈/∂q̈ = nᵀJ and d̈ at q̈ = 0 = n·J̇q̇ per point."""
        self._bound()
        normal = self.normal
        gain = np.matmul(normal, snapshot.jacobians)                  # (k, n): nᵀJ
        d = snapshot.positions @ normal - getattr(self, '_offset')
        return d, snapshot.point_velocities() @ normal, gain, snapshot.jdot_qdot @ normal


@dataclass(frozen=True, eq=False)
class BoxBarrier(_CellBarrier):
    """Eq. (17) of every control point against a keep-out box (axis-aligned or rotated).

    In the box frame, x = Rᵀ(p − c); the closest point of the box is clip(x, −e, e) and the
    offset δ = x − clip(x, −e, e) is nonzero on the axes where the point is beyond a face.
    Outside, with ρ = ‖δ‖ and the unit normal n = R δ/ρ (the gradient of the distance):

        d = ρ − r,   ḋ = n·ṗ,   d̈ = n·(J q̈ + J̇q̇) + (‖P ẋ‖² − ḋ²)/ρ,

    with ẋ = Rᵀṗ and P the projection on the axes beyond a face. The last term is the
    curvature of the distance: 0 in front of a face (one axis: a plane), ‖ṗ⊥‖²/ρ next to an
    edge (two axes: the distance to a line, ṗ⊥ the velocity orthogonal to n and to the
    edge) and (‖ṗ‖² − ḋ²)/ρ at a corner (three axes: the distance to a point, as for a
    sphere). It is ≥ 0: the distance to a convex set curves away.

    A point inside the box (or within 1e-9 m of its surface) gets the signed distance
    d = −(depth to the nearest face) − r < 0, so h < 0, with n the outward normal of that
    face: ḋ = n·ṗ, d̈ = n·p̈, and its escape row accelerates it out through that face.

    Attributes:
        center: (3,) the box's centre c, world frame, m.
        half_sizes: (3,) its half extents e along its own axes, m, each > 0.
        rotation: (3, 3) R, the box's axes as columns in the world frame (world_R_box);
            None: axis-aligned.
        name: label of the barrier (its key in ``ArmCommand.cell_barrier``).
        margin_m: clearance added to the radii, m; None: the filter's ``safety_margin``
            (0 when used without a filter).
        radius_m: (k,) control-point radii, m; None until bound to a filter.
        a_max: braking deceleration of eq. (17), m/s²; None until bound (the filter's).
    """

    center: ArrayLike
    half_sizes: ArrayLike
    rotation: ArrayLike | None = None
    name: str = 'box'
    margin_m: float | None = None
    radius_m: ArrayLike | None = None
    a_max: float | None = None

    def __post_init__(self) -> None:
        _check_name('box', self.name)
        what = f'box barrier {self.name!r}'
        center = finite_vector(f'{what}: center', self.center, 3, 'x, y, z in m')
        half = finite_vector(f'{what}: half_sizes', self.half_sizes, 3, 'm')
        if np.any(half <= 0.0):
            raise ConfigError(f'{what}: half_sizes must be > 0 [m], got {shown(self.half_sizes)}')
        object.__setattr__(self, 'center', _frozen(center.copy()))
        object.__setattr__(self, 'half_sizes', _frozen(half.copy()))
        if self.rotation is not None:
            try:
                rotation = np.array(self.rotation, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f'{what}: rotation must be a 3x3 matrix, got '
                                  f'{self.rotation!r}') from exc
            if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
                raise ConfigError(f'{what}: rotation must be a finite 3x3 matrix, got '
                                  f'{shown(self.rotation)}')
            error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
            if error > _ROTATION_TOL or np.linalg.det(rotation) <= 0.0:
                raise ConfigError(f'{what}: rotation must be a rotation matrix (orthonormal '
                                  f'columns to {_ROTATION_TOL:g}, det +1), got '
                                  f'{shown(self.rotation)}')
            object.__setattr__(self, 'rotation', _frozen(rotation))
        self._check_common('box')

    def distance_rates(self, snapshot: KinematicsSnapshot
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the box's d, ḋ, ∂d̈/∂q̈ and d̈ at q̈ = 0 per point (class docstring)."""
        clearance = self._bound()
        rotation, half = self.rotation, self.half_sizes
        jacobians = snapshot.jacobians
        x = snapshot.positions - self.center
        x_dot = snapshot.point_velocities()                             # ṗ, (k, 3)
        if rotation is not None:  # into the box frame: row vectors times R = (Rᵀ·)ᵀ
            x, x_dot = x @ rotation, x_dot @ rotation
        # δ = x − clip(x, −e, e): nonzero on the axes beyond a face.
        delta = x - np.minimum(np.maximum(x, -half), half)
        beyond = delta != 0.0
        rho = np.sqrt((delta * delta).sum(axis=1))
        outside = rho > _ON_SURFACE_M
        everywhere = bool(outside.all())
        if everywhere:
            normal = delta / rho[:, None]
            signed = rho
        else:  # inside or on the surface: the nearest face (largest excess) and its depth
            excess = np.abs(x) - half
            nearest = np.argmax(excess, axis=1)
            rows = np.arange(x.shape[0])
            face = np.zeros_like(x)
            face[rows, nearest] = np.where(x[rows, nearest] < 0.0, -1.0, 1.0)
            rho = np.where(outside, rho, 1.0)
            normal = np.where(outside[:, None], delta / rho[:, None], face)
            signed = np.where(outside, rho, excess[rows, nearest])
        d_dot = (normal * x_dot).sum(axis=1)
        across = x_dot * beyond                                         # P ẋ
        curvature = ((across * across).sum(axis=1) - d_dot * d_dot) / rho
        if not everywhere:
            curvature = np.where(outside, curvature, 0.0)
        if rotation is not None:
            normal = normal @ rotation.T                                # back to the world
        gain = np.matmul(normal[:, None, :], jacobians)[:, 0]           # nᵀJ, (k, n)
        drift = (normal * snapshot.jdot_qdot).sum(axis=1) + np.maximum(curvature, 0.0)
        return signed - clearance, d_dot, gain, drift
