"""Speed and separation monitoring (SSM, ISO/TS 15066 clause 5.5.4): the industrial baseline.

Not in the paper: the safety layer a CBF filter is measured against (issue 14). The robot may
move while the separation S between it and a person is at least the protective separation
distance (ISO/TS 15066 eq. (1), with its constant-speed form, eq. (2))::

    S_p = S_h + S_r + S_s + C + Z_d + Z_r
    S_h = v_h (T_r + T_s)     the person's travel while the robot reacts and stops
    S_r = v_r T_r             the robot's travel while it reacts
    S_s = v_r T_s / 2         its braking distance, constant deceleration to rest in T_s

with T_r the reaction time (sensing, one control cycle, the command delay τ), T_s the
stopping time, C the intrusion distance (a body part reaching past what the sensor sees,
ISO 13855), Z_d and Z_r the position uncertainties of the person and of the robot, v_h the
person's approach speed (ISO 13855's K: 2.0 m/s where the separation is under 0.5 m, else
1.6 m/s) and v_r the robot's speed toward the person (its directed speed).

The monitor scales the nominal motion by s in [0, 1] so that every (robot point, person
point) pair keeps S ≥ S_p(s v_r). S_p is affine in v_r, S_p = A + B v_r with
A = S_h + C + Z_d + Z_r and B = T_r + T_s / 2, hence per pair
``s = clip((S − A) / (B v_r), 0, 1)`` and the smallest over the pairs; S < A is a
protective stop (s = 0) whatever the robot's speed, a pair moving apart (v_r ≤ 0) with
S ≥ A does not limit it.

A person's limbs (capsules between two keypoints, :mod:`cbf_safety.core.person_limbs`) are
pairs too: each arm element (sphere, link capsule) with its nearest point on each limb
(:func:`limb_separations`), so SSM measures to the same body the CBF filter keeps clear of.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.capsule_barrier import (Capsule, capsule_end_indices, checked_capsules,
                                             segment_point_distance, segment_segment_distance)
from cbf_safety.core.validation import fields_nonnegative, fields_positive

if TYPE_CHECKING:
    from cbf_safety.core.robot_model import RobotModel


@dataclass(frozen=True)
class SeparationMonitorConfig:
    """ISO/TS 15066 SSM parameters (SI).

    Attributes:
        reaction_time_s: T_r, from a person's motion to the robot starting to brake, s.
        stopping_time_s: T_s, from the robot starting to brake to rest, s.
        intrusion_distance_m: C, m.
        human_uncertainty_m: Z_d, the sensor's position uncertainty of a person point, m.
        robot_uncertainty_m: Z_r, the robot's position uncertainty, m.
        human_speed_m_s: v_h far from the robot (ISO 13855: 1.6 m/s).
        human_speed_near_m_s: v_h where the separation is under ``near_distance_m``
            (ISO 13855: 2.0 m/s).
        near_distance_m: where the faster approach speed applies (ISO 13855: 0.5 m).
    """

    reaction_time_s: float
    stopping_time_s: float
    intrusion_distance_m: float = 0.0
    human_uncertainty_m: float = 0.02
    robot_uncertainty_m: float = 0.01
    human_speed_m_s: float = 1.6
    human_speed_near_m_s: float = 2.0
    near_distance_m: float = 0.5

    def __post_init__(self) -> None:
        fields_nonnegative(self, ('reaction_time_s', 'stopping_time_s', 'intrusion_distance_m',
                                  'human_uncertainty_m', 'robot_uncertainty_m',
                                  'near_distance_m'))
        fields_positive(self, ('human_speed_m_s', 'human_speed_near_m_s'))

    @classmethod
    def from_limits(cls, delay_s: float, period_s: float, sensing_latency_s: float,
                    max_joint_velocity: float, max_joint_acceleration: float,
                    **others: float) -> SeparationMonitorConfig:
        """Build the config from the robot's timing and limits (all times s).

        T_r = sensing latency + one control period + the command delay τ; T_s = the time a
        joint needs from its velocity limit to rest, ``q̇_max / q̈_max``; the other fields
        as given.
        """
        return cls(reaction_time_s=sensing_latency_s + period_s + delay_s,
                   stopping_time_s=max_joint_velocity / max_joint_acceleration, **others)

    def human_speed(self, separation_m: ArrayLike) -> np.ndarray:
        """v_h (m/s) at each separation (m): ISO 13855's K by distance."""
        near = np.asarray(separation_m, dtype=float) < self.near_distance_m
        return np.where(near, self.human_speed_near_m_s, self.human_speed_m_s)

    def standstill_distance(self, separation_m: ArrayLike) -> np.ndarray:
        """Return A = S_h + C + Z_d + Z_r (m): S_p of a robot at rest, at each separation."""
        reach = self.human_speed(separation_m) * (self.reaction_time_s + self.stopping_time_s)
        return (reach + self.intrusion_distance_m + self.human_uncertainty_m
                + self.robot_uncertainty_m)

    @property
    def speed_factor_s(self) -> float:
        """B = T_r + T_s / 2 (s): S_p grows by B metres per m/s of the robot's speed."""
        return self.reaction_time_s + 0.5 * self.stopping_time_s


def protective_separation(config: SeparationMonitorConfig, robot_speed_m_s: ArrayLike,
                          separation_m: ArrayLike) -> np.ndarray:
    """S_p (m) of ISO/TS 15066 eq. (1)-(2) for the robot's directed speed v_r (m/s).

    ``separation_m`` only chooses the person's approach speed (ISO 13855's K).
    """
    v = np.maximum(np.asarray(robot_speed_m_s, dtype=float), 0.0)
    return config.standstill_distance(separation_m) + config.speed_factor_s * v


def pair_separations(robot_points: ArrayLike, robot_velocities: ArrayLike,
                     robot_radii: ArrayLike, person_points: ArrayLike,
                     person_radii: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Return S and v_r of every (robot point, person point) pair, each (n_robot, n_person).

    S is the separation (m, surface to surface of the spheres), v_r the robot's directed
    speed (m/s): the robot point's velocity along the unit vector toward the person point,
    > 0 closing, ≤ 0 moving apart (the person's own speed is v_h, taken as the worst case).
    """
    p = np.asarray(robot_points, dtype=float).reshape(-1, 3)
    v = np.asarray(robot_velocities, dtype=float).reshape(-1, 3)
    o = np.asarray(person_points, dtype=float).reshape(-1, 3)
    towards = o[None, :, :] - p[:, None, :]
    centre = np.linalg.norm(towards, axis=2)
    unit = towards / np.maximum(centre, 1e-12)[:, :, None]
    separation = (centre - np.asarray(robot_radii, dtype=float).reshape(-1, 1)
                  - np.asarray(person_radii, dtype=float).reshape(1, -1))
    return separation, np.einsum('ijk,ik->ij', unit, v)


def speed_scale(config: SeparationMonitorConfig, separation_m: ArrayLike,
                robot_speed_m_s: ArrayLike) -> float:
    """Return the largest s in [0, 1] with S ≥ S_p(s v_r) for every pair (0: protective stop).

    Args:
        config: the SSM parameters.
        separation_m: S of each pair (any shape), m.
        robot_speed_m_s: v_r of each pair at the nominal motion (same shape), m/s.
    """
    s = np.asarray(separation_m, dtype=float).ravel()
    v = np.asarray(robot_speed_m_s, dtype=float).ravel()
    if s.size == 0:
        return 1.0
    slack = s - config.standstill_distance(s)
    if np.any(slack < 0.0):
        return 0.0
    closing = v > 0.0
    if not np.any(closing):
        return 1.0
    allowed = slack[closing] / (config.speed_factor_s * v[closing])
    return float(np.clip(allowed.min(), 0.0, 1.0))


def arm_surface(points: np.ndarray, velocities: np.ndarray, radii: np.ndarray,
                capsule_ends: np.ndarray, capsule_radii: np.ndarray, persons: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the arm's points SSM measures from, their velocities and radii.

    The control-point spheres (points (k, 3) m, velocities (k, 3) m/s, radii (k,) m) and, on
    each link capsule (``capsule_ends`` (L, 2) indices of its end points, ``capsule_radii``
    (L,) m), the point nearest to each person point (P, 3), moving as the material point of
    the segment there moves.
    """
    if not capsule_ends.size or not persons.size:
        return points, velocities, radii
    a, b = points[capsule_ends[:, 0], None, :], points[capsule_ends[:, 1], None, :]
    va, vb = velocities[capsule_ends[:, 0], None, :], velocities[capsule_ends[:, 1], None, :]
    nearest = segment_point_distance(a, b, persons[None, :, :])       # (L, P)
    s = nearest.s[:, :, None]
    moving = (1.0 - s) * va + s * vb
    count = persons.shape[0]
    return (np.vstack([points, nearest.closest.reshape(-1, 3)]),
            np.vstack([velocities, moving.reshape(-1, 3)]),
            np.concatenate([radii, np.repeat(capsule_radii, count)]))


def limb_separations(points: np.ndarray, velocities: np.ndarray, radii: np.ndarray,
                     capsule_ends: np.ndarray, capsule_radii: np.ndarray,
                     person_points: np.ndarray, segments: np.ndarray,
                     segment_radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return S and v_r (each (E, M)) of every arm element against every limb of a person.

    The elements are the control-point spheres (points (k, 3) m, velocities (k, 3) m/s,
    radii (k,) m) and the link capsules (``capsule_ends`` (L, 2), ``capsule_radii`` (L,) m);
    a limb is the segment between two person points (``segments`` (M, 2) indices into
    ``person_points`` (P, 3) m) with radius ``segment_radii`` (M,) m. S is measured between
    the nearest points of the element and of the limb (surface to surface), v_r is the
    velocity of the element's material point there along the unit vector toward the limb's.
    """
    a = person_points[segments[:, 0]][None, :, :]                     # (1, M, 3)
    b = person_points[segments[:, 1]][None, :, :]
    sphere = segment_point_distance(a, b, points[:, None, :])         # (k, M)
    towards = [sphere.normal]                                         # n: point to limb
    separation = [sphere.distance - radii[:, None]]
    moving = [np.broadcast_to(velocities[:, None, :], towards[0].shape)]
    if capsule_ends.size:
        start, end = capsule_ends[:, 0], capsule_ends[:, 1]
        link = segment_segment_distance(points[start, None, :], points[end, None, :], a, b)
        s = link.s[:, :, None]                                        # (L, M, 1)
        towards.append(-link.normal)                                  # n: limb to capsule
        separation.append(link.distance - capsule_radii[:, None])
        moving.append((1.0 - s) * velocities[start, None, :] + s * velocities[end, None, :])
    unit, velocity = np.concatenate(towards), np.concatenate(moving)
    closing = np.einsum('ijk,ijk->ij', unit, velocity)
    return np.concatenate(separation) - segment_radii[None, :], closing


class SeparationMonitor:
    """SSM for one arm: the speed scale s of its measured motion against the persons' points.

    The same object scales the nominal motion in the offline replay
    (``--method ssm``) and in the live ``safety_filter`` (``method: ssm``).

    Args:
        config: the ISO/TS 15066 parameters.
        point_radii_m: (k,) the radii of the robot's control-point spheres, m.
        capsule_ends: (L, 2) for each link capsule the indices of its two control points.
        capsule_radii_m: (L,) the capsules' radii, m.
    """

    def __init__(self, config: SeparationMonitorConfig, point_radii_m: ArrayLike,
                 capsule_ends: ArrayLike = (), capsule_radii_m: ArrayLike = ()) -> None:
        self.config = config
        self.point_radii_m = np.asarray(point_radii_m, dtype=float).reshape(-1)
        self.capsule_ends = np.asarray(capsule_ends, dtype=int).reshape(-1, 2)
        self.capsule_radii_m = np.asarray(capsule_radii_m, dtype=float).reshape(-1)
        if self.capsule_radii_m.shape[0] != self.capsule_ends.shape[0]:
            raise ValueError(f'{self.capsule_ends.shape[0]} capsules, '
                             f'{self.capsule_radii_m.shape[0]} capsule radii')

    @classmethod
    def for_robot(cls, config: SeparationMonitorConfig, robot: RobotModel,
                  capsules: Sequence[Capsule | tuple[str, str, str, float]] = ()
                  ) -> SeparationMonitor:
        """Return the monitor of this robot's control-point spheres and link capsules.

        Raises:
            ConfigError: a capsule names a control point the robot does not have.
        """
        links = checked_capsules('SSM', capsules, required=False)
        return cls(config, [p.radius for p in robot.control_points],
                   capsule_end_indices('SSM', links, robot), [c.radius_m for c in links])

    def scale(self, positions: ArrayLike, velocities: ArrayLike, person_points: ArrayLike,
              person_radii_m: ArrayLike, segments: ArrayLike | None = None,
              segment_radii_m: ArrayLike | None = None) -> float:
        """Return :func:`speed_scale` of the arm at this state against the person points.

        Args:
            positions: (k, 3) the control points now (measured), m.
            velocities: (k, 3) their velocities, m/s.
            person_points: (P, 3) the tracked points of the persons, m; none: s = 1.
            person_radii_m: (P,) their radii, m.
            segments: (M, 2) the persons' limbs, indices into the points (see
                :func:`~cbf_safety.core.person_limbs.limb_segments`); None: no limbs. Each
                limb counts with its nearest point (:func:`limb_separations`).
            segment_radii_m: (M,) the limbs' radii, m (floored at the points' floor, the
                caller's obstacle radius, as the radii are).
        """
        persons = np.asarray(person_points, dtype=float).reshape(-1, 3)
        if not persons.shape[0]:
            return 1.0
        position = np.asarray(positions, dtype=float)
        velocity = np.asarray(velocities, dtype=float)
        points, moving, radii = arm_surface(position, velocity, self.point_radii_m,
                                            self.capsule_ends, self.capsule_radii_m, persons)
        separation, closing = pair_separations(points, moving, radii, persons, person_radii_m)
        if segments is not None and np.size(segments):
            limbs = np.asarray(segments, dtype=np.intp).reshape(-1, 2)
            limb_s, limb_v = limb_separations(
                position, velocity, self.point_radii_m, self.capsule_ends,
                self.capsule_radii_m, persons, limbs,
                np.asarray(segment_radii_m, dtype=float).reshape(-1))
            separation = np.concatenate([separation.ravel(), limb_s.ravel()])
            closing = np.concatenate([closing.ravel(), limb_v.ravel()])
        return speed_scale(self.config, separation, closing)
