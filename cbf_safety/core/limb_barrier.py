"""A person's limbs as capsules: eq. (17) on the distance of the arm to a keypoint segment.

A limb is the segment between two tracked obstacle points (keypoints: elbow and wrist for
a forearm), plus a radius: row (i, j) of ``ObstacleSet.segments``, radius
``ObstacleSet.segment_radii``. Spheres at the keypoints alone leave the middle of a limb
uncovered: a forearm 0.6 m long may sweep across a link with both keypoints 0.3 m clear of
it. The robot's elements are the spheres at its control points and, optionally, link
capsules (the :class:`~cbf_safety.core.capsule_barrier.Capsule` tuples of
:class:`~cbf_safety.core.capsule_barrier.CapsuleBarrier`). For element e and limb m:

    d = ρ_em − r_e − R_m − safety_margin,   R_m = max(segment_radii[m], obstacle_radius),

ρ_em the distance between the centre lines, r_e the sphere's or the capsule's radius, and
R_m the limb's radius floored at the filter's ``obstacle_radius`` as the points' radii are
(``obstacle_radius`` itself without ``segment_radii``). Then h(d, ḋ) of eq. (17) and the
rows ḣ ≥ −γh of eq. (18) through :func:`~cbf_safety.core.arm_barriers.
distance_velocity_rows` (escape rows included).

Rates, as derived in :mod:`cbf_safety.core.capsule_barrier`. The limb's closest point
c = k_i + t(k_j − k_i) moves, at the frozen t, with the keypoints' velocities and
accelerations interpolated there, (1 − t)k̇_i + t k̇_j and (1 − t)k̈_i + t k̈_j; the robot's
closest point likewise with p̈ = J q̈ + J̇q̇ of eq. (16) at the control points (Jacobians
and J̇q̇ from the model's snapshot, Pinocchio). So d̈ is affine in q̈:

- sphere at control point p against the limb (segment–point with the roles swapped: the
  segment is the obstacle's, :func:`~cbf_safety.core.capsule_barrier.segment_point_rates`),
  n = (c − p)/ρ from the robot to the limb, w = ċ − ṗ:

      ḋ = n·w,   ∂d̈/∂q̈ = −nᵀJ_p,
      d̈ at q̈ = 0 = n·((1 − t)k̈_i + t k̈_j − J̇_p q̇) + (‖w‖² − ḋ² − ‖k_j − k_i‖² ṫ²)/ρ;

- capsule [a, b] (closest point a + s(b − a)) against the limb (segment–segment,
  :func:`~cbf_safety.core.capsule_barrier.segment_segment_rates`), n from the limb to the
  robot, w the relative velocity at the frozen (s, t):

      ḋ = n·w,   ∂d̈/∂q̈ = nᵀ((1 − s)J_a + s J_b),
      d̈ at q̈ = 0 = n·((1 − s)J̇_a q̇ + s J̇_b q̇ − (1 − t)k̈_i − t k̈_j)
                    + (‖w‖² − ḋ² − σ̇ᵀHσ̇)/ρ,

  the general rule over the free parameters σ ⊆ (s, t) (strictly inside (0, 1)), H the
  Hessian of ½‖c_robot − c_limb‖² in them and σ̇ = −H⁻¹g from the closest-point condition.

Occluded keypoints: a limb with a non-finite position, velocity or acceleration at either
end (or a non-finite radius) gives inactive rows: d = :data:`INACTIVE_DISTANCE_M`, ḋ = 0,
gain and drift 0, so h = d and the row 0·q̈ ≥ −γd always holds; the row count and order do
not change with occlusion (``ArmCommand.cell_barrier[name]`` stays aligned), and no NaN
reaches the QP from this barrier. The visible keypoint stays covered by the obstacle
barrier's point rows; that barrier has no such rule for the occluded point itself (NaN
rows: the QP fails and the filter stops): upstream, hold such a point or drop it (as
:mod:`~cbf_safety.core.obstacle_inputs` drops non-finite samples) and re-index
``segments``.

Lengths in m, velocities in m/s, accelerations in m/s² (rad, rad/s, rad/s² for joints).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Sequence

import numpy as np

from cbf_safety.core.arm_barriers import distance_velocity_rows
from cbf_safety.core.barriers import BarrierRows
from cbf_safety.core.capsule_barrier import (BoundToFilter, Capsule, capsule_ends,
                                             checked_capsules, fixed_order_gain,
                                             segment_point_rates, segment_segment_rates)
from cbf_safety.core.errors import BadInputError, ConfigError

if TYPE_CHECKING:  # annotations only: arm_safety_filter imports arm_barriers, as this does
    from cbf_safety.core.arm_safety_filter import ArmSafetyFilterConfig, ObstacleSet
    from cbf_safety.core.robot_model import KinematicsSnapshot, RobotModel

#: d of the rows of a limb with an occluded keypoint, m: farther than anything tracked, so
#: h = d ≫ 0 and the row never binds (finite: the QP takes no infinite bounds).
INACTIVE_DISTANCE_M = 1e3


@dataclass(frozen=True)
class _Bound:
    """What :meth:`LimbBarrier.bind` resolves: radii, capsule ends and the filter's numbers."""

    sphere_clearance: np.ndarray   # (k,) control point radius + obstacle radius + margin, m
    capsule_clearance: np.ndarray  # (L,) capsule radius + obstacle radius + margin, m
    ends: np.ndarray               # (2L,) capsule start then end control-point indices
    interleaved: np.ndarray        # (2L,) start_0, end_0, start_1, ...: (L, 6, n) Jacobians
    a_max: float
    obstacle_radius_m: float
    margin_m: float

    @property
    def elements(self) -> int:
        """Number of robot elements E = k spheres + L capsules."""
        return self.sphere_clearance.shape[0] + self.capsule_clearance.shape[0]


@dataclass(frozen=True, eq=False)
class LimbBarrier(BoundToFilter):
    """Eq. (17) of every robot element against every limb (a segment between two points).

    Follows :class:`~cbf_safety.core.arm_barriers.ArmBarrier`: pass it to
    ``ArmSafetyFilter(..., barriers=[LimbBarrier(...)])``, which binds it (the control
    points' radii, the capsules' control points, a_max, obstacle_radius and safety_margin
    from its config). The robot's elements are its k control-point spheres, then the L
    capsules in the order given; the limbs are the M rows of ``ObstacleSet.segments``
    (none: no row). Row r = m·E + e for limb m and element e (E = k + L); d, ḋ and d̈ as
    derived in the module docstring; the rows of a limb with an occluded (non-finite)
    keypoint are inactive (h = :data:`INACTIVE_DISTANCE_M`).

    Example::

        LimbBarrier(capsules=(('forearm', 'elbow', 'wrist', 0.10),), max_limbs=4)
        ObstacleSet(keypoints, velocities, accelerations,
                    segments=np.array([[0, 1], [1, 2]]), segment_radii=np.array([0.06, 0.05]))

    Attributes:
        capsules: link capsules, each a :class:`~cbf_safety.core.capsule_barrier.Capsule`
            or a tuple (name, start point, end point, radius_m); none: the spheres only.
        max_limbs: the most limbs an obstacle set is expected to hold, >= 1: the QP is
            sized for E·max_limbs rows (:meth:`max_rows`). A set with more limbs still gets
            all its rows; the filter's QP then grows, once.
        name: label of the barrier (its key in ``ArmCommand.cell_barrier``).
    """

    KIND = 'limb barrier'

    capsules: Sequence[Capsule | tuple[str, str, str, float]] = ()
    max_limbs: int = 4
    name: str = 'limbs'
    _bound: _Bound | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        """Check the name, the capsules and max_limbs; keep the capsules as Capsules."""
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f'limb barrier name must be a non-empty string, got '
                              f'{self.name!r}')
        what = f'limb barrier {self.name!r}'
        capsules = checked_capsules(what, self.capsules, required=False)
        object.__setattr__(self, 'capsules', capsules)
        try:
            if isinstance(self.max_limbs, bool):
                raise TypeError
            limbs = operator.index(self.max_limbs)
        except TypeError as exc:
            raise ConfigError(f'{what}: max_limbs must be an integer, got '
                              f'{self.max_limbs!r}') from exc
        if limbs < 1:
            raise ConfigError(f'{what}: max_limbs must be >= 1, got {limbs}')
        object.__setattr__(self, 'max_limbs', limbs)

    def bind(self, robot: RobotModel, config: ArmSafetyFilterConfig) -> LimbBarrier:
        """Return a copy bound to this robot's control points and the filter's config.

        Raises:
            ConfigError: a capsule names a control point the robot does not have.
        """
        start, end = capsule_ends(f'limb barrier {self.name!r}', self.capsules, robot)
        margin = float(config.safety_margin)
        obstacle_radius = float(config.obstacle_radius)
        spheres = np.array([p.radius for p in robot.control_points], dtype=float)
        capsules = np.array([c.radius_m for c in self.capsules], dtype=float)
        ends = np.array(start + end, dtype=np.intp)
        bound = _Bound(sphere_clearance=_frozen(spheres + obstacle_radius + margin),
                       capsule_clearance=_frozen(capsules + obstacle_radius + margin),
                       ends=_frozen(ends),
                       interleaved=_frozen(ends.reshape(2, -1).T.reshape(-1).copy()),
                       a_max=float(config.a_max), obstacle_radius_m=obstacle_radius,
                       margin_m=margin)
        copy = replace(self)
        object.__setattr__(copy, '_bound', bound)
        return copy

    @property
    def element_count(self) -> int | None:
        """E, the robot's elements: k control-point spheres + L capsules (None unbound)."""
        return None if self._bound is None else self._bound.elements

    def max_rows(self, obstacle_count: int) -> int:
        """Return E·max_limbs, or 0 without obstacle points (no point, no limb).

        Not E·N: limbs are not points, M may exceed N (a point ends several limbs).
        """
        return self._state().elements * self.max_limbs if int(obstacle_count) > 0 else 0

    def _limbs(self, obstacles: ObstacleSet) -> np.ndarray | None:
        """Return the (M, 2) limb indices, or None without limbs; raise if malformed."""
        segments = obstacles.segments
        if segments is None:
            return None
        limbs = np.asarray(segments)
        if not limbs.size:
            return None
        count = obstacles.count
        if (limbs.ndim != 2 or limbs.shape[1] != 2
                or not np.issubdtype(limbs.dtype, np.integer)):
            raise BadInputError(f'limb barrier {self.name!r}: segments must be (M, 2) '
                                f'integer point indices, got {limbs.dtype} {limbs.shape}')
        if limbs.min() < 0 or limbs.max() >= count:
            raise BadInputError(f'limb barrier {self.name!r}: segments index points 0 to '
                                f'{count - 1}, got {limbs.min()} to {limbs.max()}')
        radii = obstacles.segment_radii
        if radii is not None and np.shape(radii) != (limbs.shape[0],):
            raise BadInputError(f'limb barrier {self.name!r}: segment_radii must be '
                                f'({limbs.shape[0]},), one per limb, got {np.shape(radii)}')
        return limbs

    def distance_rates(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return d (M·E,) m, ḋ m/s, ∂d̈/∂q̈ (M·E, n) and d̈ at q̈ = 0 m/s², row m·E + e.

        d includes the filter's safety margin (add ``margin_m`` back for the true surface
        distance); the rows of a limb with an occluded keypoint are inactive (d =
        :data:`INACTIVE_DISTANCE_M`, the rest 0).

        Raises:
            BadInputError: ``segments`` is not (M, 2) integer indices of the points, or
                ``segment_radii`` not one per limb.
        """
        state = self._state()
        n = snapshot.jacobians.shape[2]
        limbs = self._limbs(obstacles)
        if limbs is None:
            return np.zeros(0), np.zeros(0), np.zeros((0, n)), np.zeros(0)
        count, elements = limbs.shape[0], state.elements
        # The keypoints component-major (quantity, x/y/z, N); a limb is visible if both
        # its ends are finite (and its radius).
        points = np.array((obstacles.positions.T, obstacles.velocities.T,
                           obstacles.accelerations.T), dtype=float)
        finite = np.logical_and.reduce(np.isfinite(points), (0, 1))      # (N,)
        valid = finite[limbs[:, 0]]
        valid &= finite[limbs[:, 1]]
        extra = None
        if obstacles.segment_radii is not None:
            extra = np.asarray(obstacles.segment_radii, dtype=float) - state.obstacle_radius_m
            np.maximum(extra, 0.0, out=extra)
            valid &= np.isfinite(extra)
        d = np.empty((count, elements))
        d_dot = np.empty((count, elements))
        gain = np.empty((count, elements, n))
        drift = np.empty((count, elements))
        if np.logical_and.reduce(valid, None):
            start = points[:, :, limbs[:, 0]]                           # (3, 3, M)
            span = points[:, :, limbs[:, 1]]
            span -= start
            self._fill(state, snapshot, start, span, extra, d, d_dot, gain, drift)
        else:  # occluded keypoints (rare): the visible limbs, then the inactive rows
            chosen = np.flatnonzero(valid)
            d.fill(INACTIVE_DISTANCE_M)
            for out in (d_dot, gain, drift):
                out.fill(0.0)
            if chosen.size:
                parts = (np.empty((chosen.size, elements)), np.empty((chosen.size, elements)),
                         np.empty((chosen.size, elements, n)),
                         np.empty((chosen.size, elements)))
                start = points[:, :, limbs[chosen, 0]]
                span = points[:, :, limbs[chosen, 1]]
                span -= start
                self._fill(state, snapshot, start, span,
                           None if extra is None else extra[chosen], *parts)
                for out, part in zip((d, d_dot, gain, drift), parts):
                    out[chosen] = part
        return (d.reshape(-1), d_dot.reshape(-1), gain.reshape(count * elements, n),
                drift.reshape(-1))

    @staticmethod
    def _fill(state: _Bound, snapshot: KinematicsSnapshot, start: np.ndarray,
              span: np.ndarray, extra: np.ndarray | None, d: np.ndarray, d_dot: np.ndarray,
              gain: np.ndarray, drift: np.ndarray) -> None:
        """Write d, ḋ, ∂d̈/∂q̈, d̈ at q̈ = 0 of finite limbs (M', E) into the given arrays.

        Args:
            start, span: (3, 3, M') the limbs' k_i and k_j − k_i: position, velocity,
                acceleration (first axis), x, y, z (second).
            extra: (M',) how much each limb's radius exceeds the obstacle radius, m.
        """
        k = state.sphere_clearance.shape[0]
        capsules = state.capsule_clearance.shape[0]
        limb_a, limb_u = start[:, :, :, None], span[:, :, :, None]      # (3, 3, M', 1)
        # The control points at q̈ = 0: position, velocity, J̇q̇ (3, 3, k).
        robot = np.array((snapshot.positions.T, snapshot.point_velocities().T,
                          snapshot.jdot_qdot.T))
        # Spheres: the limb is the segment, the control point the point; n to the limb.
        rho, rate, accel, _, _, normal = segment_point_rates(limb_a, limb_u, robot[:, :, None])
        np.subtract(rho, state.sphere_clearance, out=d[:, :k])
        d_dot[:, :k] = rate
        drift[:, :k] = accel
        normal *= -1.0                                                  # ∂d̈/∂q̈ = −nᵀJ_p
        fixed_order_gain(normal.transpose(1, 2, 0), snapshot.jacobians[None], out=gain[:, :k])
        if capsules:
            ends = robot[:, :, state.ends, None].swapaxes(2, 3)         # (3, 3, 1, 2L)
            side_a = ends[:, :, :, :capsules]
            rho, rate, accel, s, _, _, _, normal = segment_segment_rates(
                side_a, ends[:, :, :, capsules:] - side_a, limb_a, limb_u)   # (M', L)
            np.subtract(rho, state.capsule_clearance, out=d[:, k:])
            d_dot[:, k:] = rate
            drift[:, k:] = accel
            # ∂d̈/∂q̈ = ((1 − s)n)ᵀJ_a + (s n)ᵀJ_b, n from the limb to the capsule.
            normal_t = normal.transpose(1, 2, 0)                        # (M', L, 3)
            coefficients = np.empty(normal_t.shape[:2] + (6,))
            np.multiply(normal_t, s[:, :, None], out=coefficients[:, :, 3:])
            np.subtract(normal_t, coefficients[:, :, 3:], out=coefficients[:, :, :3])
            jacobians = np.take(snapshot.jacobians, state.interleaved, axis=0).reshape(
                1, capsules, 6, -1)
            fixed_order_gain(coefficients, jacobians, out=gain[:, k:])
        if extra is not None:
            d -= extra[:, None]

    def rows(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet) -> BarrierRows:
        """Return the eq. (17) rows of every limb/element pair (row m·E + e)."""
        d, d_dot, gain, drift = self.distance_rates(snapshot, obstacles)
        if not d.shape[0]:  # no limb: no row
            return BarrierRows(d, gain, drift, d, escape_lg=gain, escape_lf=drift)
        return distance_velocity_rows(d, d_dot, gain, drift, self._state().a_max)


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array
