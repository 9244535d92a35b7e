"""Link capsules: eq. (17) on the distance of a segment of the arm to every obstacle point.

A capsule covers a link: the segment between two control points a(q) and b(q) of the
robot model, plus a radius. Their positions, Jacobians and J̇q̇ come from the model's
snapshot (Pinocchio), so the second-order kinematics of eq. (16), p̈ = J q̈ + J̇q̇, holds at
both ends and, the closest point being c = a + s(b − a), the distance's acceleration d̈ is
affine in q̈. Where spheres at the control points leave gaps along a link (a point may
pass between two spheres), the capsule has none.

Geometry of one capsule against one obstacle point o (the segment–point distance, see
:func:`segment_point_distance`), u = b − a:

    s = clip(((o − a)·u)/‖u‖², 0, 1),   c = a + s u,   e = c − o,   ρ = ‖e‖,   n = e/ρ,
    d = ρ − r_capsule − R_obstacle − margin.

Rates. ρ(a, b, o) = min over s' ∈ [0, 1] of ‖a + s'u − o‖, so its gradient is that of the
minimand at the minimiser (the envelope theorem): ∂ρ/∂a = (1 − s)n, ∂ρ/∂b = s n,
∂ρ/∂o = −n, and with w = (1 − s)ȧ + s ḃ − ȯ, the velocity of the material point of the
segment at the frozen s relative to the obstacle,

    ḋ = n·w.

(ė = w + ṡu; in the interior n ⟂ u, at a clipped end ṡ = 0: n·ė = n·w either way.)
Differentiating ḋ = n·ė with ṅ = (ė − (n·ė)n)/ρ:

    d̈ = n·ë + (‖ė‖² − ḋ²)/ρ,   ë = (1 − s)ä + s b̈ − ö + 2ṡ u̇ + s̈ u,   u̇ = ḃ − ȧ,

where n·u = 0 removes s̈ in the interior (s̈ = 0 at a clipped end). In the interior the
closest-point condition e·u = 0 holds at all times; its derivative ė·u + e·u̇ = 0 gives

    ṡ ‖u‖² = −(w·u + e·u̇)        (interior; ṡ = 0 at a clipped end).

Substituting w·u = −ṡ‖u‖² − e·u̇ into ‖ė‖² = ‖w‖² + 2ṡ w·u + ṡ²‖u‖² gives
‖ė‖² = ‖w‖² − ṡ²‖u‖² − 2ṡρ n·u̇, so the 2ṡ n·u̇ terms cancel and

    d̈ = n·((1 − s)ä + s b̈ − ö) + (‖w‖² − ḋ² − ‖u‖² ṡ²)/ρ.

The last term is the curvature of the distance: that of the distance to a point,
(‖w‖² − ḋ²)/ρ, less the part of the relative motion taken up by the closest point sliding
along the segment (a point moving parallel to a fixed segment keeps d̈ = 0). With
ä = J_a q̈ + J̇_a q̇ and b̈ = J_b q̈ + J̇_b q̇:

    ∂d̈/∂q̈ = nᵀ((1 − s)J_a + s J_b),
    d̈ at q̈ = 0 = n·((1 − s)J̇_a q̇ + s J̇_b q̇ − a_obs) + (‖w‖² − ḋ² − ‖u‖² ṡ²)/ρ.

The same as the result of the general rule for the distance between two convex sets
parameterised by σ (here σ = s, the Hessian of ½‖e‖² in σ is ‖u‖²):
ρρ̈ = ‖w‖² − ρ̇² + e·ä_frozen − σ̇ᵀHσ̇ over the free parameters, which
:func:`segment_segment_distance` applies to two segments.

Degenerate cases: a segment shorter than 1e-9 m (start and end at the same point) is a
sphere at a (s = 0, ṡ = 0); an obstacle point within 1e-9 m of the segment gets a fixed
direction n, +z (+x if the segment is along z) made orthogonal to the segment in the
interior, and a zero curvature term, as
:class:`~cbf_safety.core.barriers.DistanceVelocityBarrier` does for coincident centres.

Segment–segment (:func:`segment_segment_distance`, a person's limb as a capsule between two
keypoints) is provided as a pure function, with its rates; this barrier takes the obstacle
points (:class:`~cbf_safety.core.arm_safety_filter.ObstacleSet`), each a sphere, and
:class:`~cbf_safety.core.limb_barrier.LimbBarrier` the limbs between them. The helpers both
share (checked capsules, their control points, the component-major rates, the gain summed
in a fixed order) live here.
Lengths in m, velocities in m/s, accelerations in m/s².
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.arm_barriers import distance_velocity_rows
from cbf_safety.core.barriers import BarrierRows
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import shown

if TYPE_CHECKING:  # annotations only: arm_safety_filter imports arm_barriers, as this does
    from cbf_safety.core.arm_safety_filter import ArmSafetyFilterConfig, ObstacleSet
    from cbf_safety.core.robot_model import KinematicsSnapshot, RobotModel

#: Below this length (m) a segment is a point: a sphere at its start.
MIN_SEGMENT_M = 1e-9
#: Below this distance (m) from the segment a point's direction n is the fixed one.
MIN_SEPARATION_M = 1e-9
# Two segments with sin² of the angle between them below this are parallel (the closest
# pair is not unique): ‖u × v‖² = ‖u‖²‖v‖² − (u·v)² ≤ _PARALLEL_SIN2 ‖u‖²‖v‖².
_PARALLEL_SIN2 = 1e-12


# --------------------------------------------------------------------------- segment–point


class SegmentPointDistance(NamedTuple):
    """The distance of points to segments and its rates, shapes as the broadcast inputs.

    Attributes:
        distance: (...,) ρ = ‖c − o‖, the distance of the point to the segment, m (the
            centre line: subtract the radii for a surface distance).
        rate: (...,) ρ̇, m/s.
        acceleration: (...,) ρ̈, m/s² (module docstring).
        s: (...,) the closest point's parameter on the segment, c = a + s(b − a), in [0, 1].
        s_rate: (...,) ṡ, 1/s (0 at a clipped end).
        normal: (..., 3) n = (c − o)/ρ, from the point to the segment.
        closest: (..., 3) the closest point c of the segment, m.
    """

    distance: np.ndarray
    rate: np.ndarray
    acceleration: np.ndarray
    s: np.ndarray
    s_rate: np.ndarray
    normal: np.ndarray
    closest: np.ndarray


def _fallback_normal(u: np.ndarray, interior: np.ndarray) -> np.ndarray:
    """Return the fixed direction for points on the segment, component-major (3, ...).

    +z, made orthogonal to the segment u (3, ...) where the closest point is interior (a
    push along the segment would not separate); +x instead where u is nearly along z.
    """
    shape = np.broadcast_shapes(u.shape[1:], interior.shape)
    u = np.broadcast_to(u, (3,) + shape)
    length = np.sqrt(np.add.reduce(u * u, 0))
    unit = u / np.where(length > 0.0, length, 1.0)
    axis = np.zeros((3,) + shape)
    along_z = np.abs(unit[2]) > 0.9
    axis[2] = np.where(along_z, 0.0, 1.0)
    axis[0] = np.where(along_z, 1.0, 0.0)
    orthogonal = axis - np.add.reduce(axis * unit, 0) * unit
    orthogonal /= np.sqrt(np.add.reduce(orthogonal * orthogonal, 0))
    return np.where(interior, orthogonal, np.array([0.0, 0.0, 1.0]).reshape(
        (3,) + (1,) * len(shape)))


def segment_point_rates(side_a: np.ndarray, span: np.ndarray, obstacle: np.ndarray
                        ) -> tuple[np.ndarray, ...]:
    """Return ρ, ρ̇, ρ̈, s, ṡ and n of segments against points, component-major.

    Args:
        side_a: (3, 3, ...) the segment's start a: position, velocity, acceleration (the
            first axis), x, y, z (the second).
        span: (3, 3, ...) u = b − a, u̇ and ü likewise.
        obstacle: (3, 3, ...) the point o, ȯ, ö likewise; the trailing axes of all three
            broadcast (e.g. (L, 1) and (1, N) for every pair).

    Returns:
        ρ, ρ̇, ρ̈, s, ṡ of the broadcast shape and n (3, ...), new arrays.
    """
    # Every numpy call here costs a few µs whatever its size (measured): few calls, each
    # on all pairs and, where it can, on several quantities at once.
    u = span[0]
    uu = np.add.reduce(u * u, 0)
    degenerate = uu < MIN_SEGMENT_M * MIN_SEGMENT_M
    any_degenerate = bool(np.logical_or.reduce(degenerate, None))
    uu_safe = np.where(degenerate, 1.0, uu) if any_degenerate else uu
    minus_inverse_uu = -1.0 / uu_safe
    pair = side_a - obstacle                                        # a − o, ȧ − ȯ, ä − ö
    t = np.add.reduce(pair[0] * u, 0)                               # ((o − a)·u)/‖u‖²
    t *= minus_inverse_uu
    if any_degenerate:
        t = np.where(degenerate, 0.0, t)
    s = np.minimum(np.maximum(t, 0.0), 1.0)
    interior = s == t  # t ∈ [0, 1]; at t = 0 or 1 exactly both one-sided rates agree on d
    if any_degenerate:
        interior &= ~degenerate
    # + s U: e = c − o, w (the relative velocity at the frozen s) and the relative
    # acceleration at the frozen s, all at once.
    pair += s * span
    e = pair[0]
    w = pair[1]
    dots = np.add.reduce(pair * e, 1)                               # e·e, e·w, e·acc
    crossed = np.add.reduce(pair[:2] * span[1::-1], 1)              # e·u̇, w·u
    rho = np.sqrt(dots[0])
    s_dot = crossed[0]
    s_dot += crossed[1]
    s_dot *= interior
    s_dot *= minus_inverse_uu                                       # −(w·u + e·u̇)/‖u‖²
    # ‖w‖² − ‖u‖² ṡ², then − ḋ², over ρ: the curvature term.
    curvature = np.add.reduce(w * w, 0)
    curvature -= uu * s_dot * s_dot
    if np.minimum.reduce(rho, None) < MIN_SEPARATION_M:  # a point on the segment (rare)
        close = rho < MIN_SEPARATION_M
        safe_rho = np.where(close, 1.0, rho)
        normal = np.where(close, _fallback_normal(u, interior), e / safe_rho)
        d_dot = np.add.reduce(normal * w, 0)
        along = np.add.reduce(normal * pair[2], 0)
        s_dot = np.where(close, 0.0, s_dot)
        curvature -= d_dot * d_dot
        curvature = np.where(close, 0.0, curvature / safe_rho)
    else:
        inverse = 1.0 / rho
        normal = e * inverse
        d_dot = dots[1] * inverse
        along = dots[2]
        along *= inverse
        curvature -= d_dot * d_dot
        curvature *= inverse
    along += curvature
    return rho, d_dot, along, s, s_dot, normal


def _component_major(vectors: Sequence[ArrayLike | None], like: np.ndarray) -> np.ndarray:
    """Return (3, 3, ...) from three (..., 3) arrays (None: zeros like ``like``)."""
    shape = np.broadcast_shapes(*(np.shape(v) for v in vectors if v is not None), like.shape)
    out = np.zeros((3, 3) + shape[:-1])
    for i, vector in enumerate(vectors):
        if vector is not None:
            out[i] = np.moveaxis(np.broadcast_to(np.asarray(vector, dtype=float), shape), -1, 0)
    return out


def _triple(name: str, values: Sequence[ArrayLike] | None, count: int
            ) -> list[ArrayLike | None]:
    if values is None:
        return [None] * count
    values = list(values)
    if len(values) != count:
        raise ValueError(f'{name} must be {count} arrays (one per point given), got '
                         f'{len(values)}')
    return values


def segment_point_distance(a: ArrayLike, b: ArrayLike, o: ArrayLike,
                           velocities: Sequence[ArrayLike] | None = None,
                           accelerations: Sequence[ArrayLike] | None = None
                           ) -> SegmentPointDistance:
    """Return the distance of points o to segments [a, b] and its first two rates.

    The closest point c = a + s(b − a), s = clip(((o − a)·(b − a))/‖b − a‖², 0, 1);
    ρ̇ = n·w and ρ̈ = n·((1 − s)ä + s b̈ − ö) + (‖w‖² − ρ̇² − ‖b − a‖² ṡ²)/ρ with
    w = (1 − s)ȧ + s ḃ − ȯ and ṡ from the closest-point condition (module docstring).
    Vectorised: the arrays broadcast over their leading axes, e.g. a, b (L, 1, 3) against
    o (N, 3) for every pair.

    Args:
        a, b: (..., 3) the segments' ends, m (a = b: a point).
        o: (..., 3) the points, m.
        velocities: (ȧ, ḃ, ȯ), each (..., 3), m/s; None: all at rest.
        accelerations: (ä, b̈, ö), each (..., 3), m/s²; None: zero.

    Returns:
        ρ, ρ̇, ρ̈, s, ṡ, n and c (:class:`SegmentPointDistance`).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    o = np.asarray(o, dtype=float)
    velocity = _triple('velocities', velocities, 3)
    acceleration = _triple('accelerations', accelerations, 3)
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,) or o.shape[-1:] != (3,):
        raise ValueError(f'segment ends and points must be (..., 3), got {a.shape}, '
                         f'{b.shape}, {o.shape}')
    like = np.broadcast_to(0.0, np.broadcast_shapes(a.shape, b.shape, o.shape))
    side_a = _component_major((a, velocity[0], acceleration[0]), like)
    side_b = _component_major((b, velocity[1], acceleration[1]), like)
    obstacle = _component_major((o, velocity[2], acceleration[2]), like)
    rho, rate, accel, s, s_dot, normal = segment_point_rates(side_a, side_b - side_a, obstacle)
    closest = side_a[0] + s * (side_b[0] - side_a[0])
    return SegmentPointDistance(*(np.asarray(x) for x in (rho, rate, accel, s, s_dot)),
                                np.moveaxis(normal, 0, -1), np.moveaxis(closest, 0, -1))


# --------------------------------------------------------------------------- segment–segment


class SegmentSegmentDistance(NamedTuple):
    """The distance between two segments and its rates, shapes as the broadcast inputs.

    Attributes:
        distance: (...,) ρ = ‖c1 − c2‖ between the closest points, m (centre lines).
        rate: (...,) ρ̇, m/s.
        acceleration: (...,) ρ̈, m/s².
        s: (...,) parameter of c1 = p0 + s(p1 − p0) on the first segment, in [0, 1].
        t: (...,) parameter of c2 = q0 + t(q1 − q0) on the second, in [0, 1].
        s_rate, t_rate: (...,) ṡ, ṫ, 1/s (0 for a parameter at a clipped end).
        normal: (..., 3) n = (c1 − c2)/ρ, from the second segment to the first.
        closest_first, closest_second: (..., 3) c1 and c2, m.
    """

    distance: np.ndarray
    rate: np.ndarray
    acceleration: np.ndarray
    s: np.ndarray
    t: np.ndarray
    s_rate: np.ndarray
    t_rate: np.ndarray
    normal: np.ndarray
    closest_first: np.ndarray
    closest_second: np.ndarray


def _closest_parameters(u: np.ndarray, v: np.ndarray, r: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Return the clamped closest-point parameters (s, t) of p0 + s u and q0 + t v.

    The standard clamped method: with r = p0 − q0, the unclamped s of the two infinite
    lines, clamped to [0, 1]; t for that s, and if t leaves [0, 1], t clamped and s
    recomputed for it (clamped). Parallel segments (a non-unique pair) take s = 0; a
    segment of zero length has its parameter 0. Component-major (3, ...) inputs.
    """
    uu = np.add.reduce(u * u, 0)
    vv = np.add.reduce(v * v, 0)
    uv = np.add.reduce(u * v, 0)
    ur = np.add.reduce(u * r, 0)
    vr = np.add.reduce(v * r, 0)
    point_u = uu < MIN_SEGMENT_M * MIN_SEGMENT_M
    point_v = vv < MIN_SEGMENT_M * MIN_SEGMENT_M
    uu_safe = np.where(point_u, 1.0, uu)
    vv_safe = np.where(point_v, 1.0, vv)
    denominator = uu * vv - uv * uv
    parallel = denominator <= _PARALLEL_SIN2 * uu * vv
    s = np.where(parallel, 0.0, (uv * vr - ur * vv) / np.where(parallel, 1.0, denominator))
    s = np.clip(s, 0.0, 1.0)
    # t of the point of the second line nearest to p0 + s u; clamp it, then s for that t.
    t = (uv * s + vr) / vv_safe
    s_low = np.clip(-ur / uu_safe, 0.0, 1.0)          # s for t = 0
    s_high = np.clip((uv - ur) / uu_safe, 0.0, 1.0)   # s for t = 1
    s = np.where(t < 0.0, s_low, np.where(t > 1.0, s_high, s))
    t = np.clip(t, 0.0, 1.0)
    # A point for a segment: its parameter is 0, the other the point's projection.
    s = np.where(point_u, 0.0, np.where(point_v, np.clip(-ur / uu_safe, 0.0, 1.0), s))
    t = np.where(point_v, 0.0, np.where(point_u, np.clip(vr / vv_safe, 0.0, 1.0), t))
    return s, t


def segment_segment_distance(p0: ArrayLike, p1: ArrayLike, q0: ArrayLike, q1: ArrayLike,
                             velocities: Sequence[ArrayLike] | None = None,
                             accelerations: Sequence[ArrayLike] | None = None
                             ) -> SegmentSegmentDistance:
    """Return the distance between segments [p0, p1] and [q0, q1] and its first two rates.

    E.g. a link's capsule against a person's limb (two keypoints): subtract both radii
    for the surface distance. Closest points by the standard clamped method
    (:func:`_closest_parameters`). With e = c1 − c2, σ the parameters strictly inside
    (0, 1) ("free"), H the Hessian of ½‖e‖² in them ([[u·u, −u·v], [−u·v, v·v]], u, v the
    directions) and g = ∂/∂τ of its gradient at frozen σ
    ([w·u + e·u̇, −(w·v + e·v̇)]), w the frozen-σ relative velocity:

        σ̇ = −H⁻¹g,   ρ̇ = n·w,   ρ̈ = n·ä_frozen + (‖w‖² − ρ̇² − σ̇ᵀHσ̇)/ρ

    over the free parameters (a clamped one is constant). For a point (q0 = q1) it is
    :func:`segment_point_distance`. Where the pair is not unique (parallel overlapping
    segments, σ̇ ill-defined) s is clamped at 0 and only t is free; ρ and ρ̇ hold, ρ̈ is
    that of the pair chosen. Points on each other (ρ < 1e-9 m): n = +z, no curvature term.

    Args:
        p0, p1: (..., 3) the first segment's ends, m.
        q0, q1: (..., 3) the second's, m.
        velocities: (ṗ0, ṗ1, q̇0, q̇1), each (..., 3), m/s; None: at rest.
        accelerations: (p̈0, p̈1, q̈0, q̈1), each (..., 3), m/s²; None: zero.
    """
    ends = [np.asarray(x, dtype=float) for x in (p0, p1, q0, q1)]
    if any(x.shape[-1:] != (3,) for x in ends):
        raise ValueError(f'segment ends must be (..., 3), got {[x.shape for x in ends]}')
    velocity = _triple('velocities', velocities, 4)
    acceleration = _triple('accelerations', accelerations, 4)
    like = np.broadcast_to(0.0, np.broadcast_shapes(*(x.shape for x in ends)))
    first0, first1, second0, second1 = (
        _component_major((x, velocity[i], acceleration[i]), like) for i, x in enumerate(ends))
    span_u, span_v = first1 - first0, second1 - second0
    rho, rate, accel, s, t, s_rate, t_rate, normal = segment_segment_rates(
        first0, span_u, second0, span_v)
    c1 = first0[0] + s * span_u[0]
    c2 = second0[0] + t * span_v[0]
    return SegmentSegmentDistance(rho, rate, accel, s, t, s_rate, t_rate,
                                  np.moveaxis(normal, 0, -1), np.moveaxis(c1, 0, -1),
                                  np.moveaxis(c2, 0, -1))


def segment_segment_rates(first0: np.ndarray, span_u: np.ndarray, second0: np.ndarray,
                          span_v: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return ρ, ρ̇, ρ̈, s, t, ṡ, ṫ and n of segment pairs, component-major.

    The core of :func:`segment_segment_distance`, without its checks and conversions (for
    a barrier's hot path).

    Args:
        first0: (3, 3, ...) the first segment's start p0: position, velocity, acceleration
            (the first axis), x, y, z (the second).
        span_u: (3, 3, ...) u = p1 − p0, u̇ and ü likewise.
        second0, span_v: (3, 3, ...) the second segment's q0 and v = q1 − q0 likewise; the
            trailing axes of all four broadcast.

    Returns:
        ρ, ρ̇, ρ̈, s, t, ṡ, ṫ of the broadcast shape and n (3, ...), from the second segment
        to the first.
    """
    u, v = span_u[0], span_v[0]
    s, t = _closest_parameters(u, v, first0[0] - second0[0])
    # e, w (frozen-σ relative velocity), frozen-σ relative acceleration.
    pair = first0 + s * span_u - second0 - t * span_v
    e, w = pair[0], pair[1]
    rho = np.sqrt(np.add.reduce(e * e, 0))
    close = rho < MIN_SEPARATION_M
    safe_rho = np.where(close, 1.0, rho)
    normal = np.where(close, np.array([0.0, 0.0, 1.0]).reshape((3,) + (1,) * rho.ndim),
                      e / safe_rho)
    rate = np.add.reduce(normal * w, 0)
    uu, vv, uv = (np.add.reduce(x * y, 0) for x, y in ((u, u), (v, v), (u, v)))
    g_s = np.add.reduce(w * u + e * span_u[1], 0)
    g_t = -np.add.reduce(w * v + e * span_v[1], 0)
    free_s = (s > 0.0) & (s < 1.0) & (uu >= MIN_SEGMENT_M * MIN_SEGMENT_M) & ~close
    free_t = (t > 0.0) & (t < 1.0) & (vv >= MIN_SEGMENT_M * MIN_SEGMENT_M) & ~close
    both = free_s & free_t
    determinant = np.where(both, uu * vv - uv * uv, 1.0)
    # Both free: σ̇ = −H⁻¹g, H⁻¹ = [[v·v, u·v], [u·v, u·u]]/det; one free: −g/H_ii.
    s_rate = np.where(both, -(vv * g_s + uv * g_t) / determinant,
                      np.where(free_s, -g_s / np.where(free_s, uu, 1.0), 0.0))
    t_rate = np.where(both, -(uv * g_s + uu * g_t) / determinant,
                      np.where(free_t, -g_t / np.where(free_t, vv, 1.0), 0.0))
    sliding = uu * s_rate ** 2 - 2.0 * uv * s_rate * t_rate + vv * t_rate ** 2   # σ̇ᵀHσ̇
    curvature = np.where(close, 0.0,
                         (np.add.reduce(w * w, 0) - rate * rate - sliding) / safe_rho)
    accel = np.add.reduce(normal * pair[2], 0) + curvature
    return rho, rate, accel, s, t, s_rate, t_rate, normal


def fixed_order_gain(coefficients: np.ndarray, jacobians: np.ndarray,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Return Σ_c coefficients[..., c] J_c, the products summed in the order c = 0, 1, ...

    Not a stacked matmul: BLAS may sum a product differently with the alignment of a fresh
    array, and a replay must give the same command bit for bit (test_closed_loop's
    determinism test).

    Args:
        coefficients: (..., C) e.g. [(1 − s)n, s n] of a capsule's two ends (C = 6).
        jacobians: (..., C, n) the matching rows of the control points' Jacobians.
        out: (..., n) where to write the result (None: a new array).
    """
    out = np.multiply(coefficients[..., 0, None], jacobians[..., 0, :], out=out)
    for c in range(1, coefficients.shape[-1]):
        out += coefficients[..., c, None] * jacobians[..., c, :]
    return out


# --------------------------------------------------------------------------- the barrier


@dataclass(frozen=True)
class Capsule:
    """A link's capsule: the segment between two control points, plus a radius.

    Attributes:
        name: label of the capsule (unique within its barrier).
        start: name of the control point at one end (a ``ControlPoint.name``).
        end: name of the control point at the other end (= ``start``: a sphere).
        radius_m: the capsule's radius around the segment, m, >= 0.
    """

    name: str
    start: str
    end: str
    radius_m: float

    def __post_init__(self) -> None:
        for what in ('name', 'start', 'end'):
            value = getattr(self, what)
            if not isinstance(value, str) or not value:
                raise ConfigError(f'capsule {what} must be a non-empty string, got {value!r}')
        try:
            radius = float(self.radius_m)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'capsule {self.name!r}: radius_m {self.radius_m!r} is not a '
                              f'number') from exc
        if not np.isfinite(radius) or radius < 0.0:
            raise ConfigError(f'capsule {self.name!r}: radius_m must be finite and >= 0 [m], '
                              f'got {shown(self.radius_m)}')
        object.__setattr__(self, 'radius_m', radius)


def _as_capsule(given: Any) -> Capsule:
    if isinstance(given, Capsule):
        return given
    if isinstance(given, (tuple, list)) and len(given) == 4:
        return Capsule(*given)
    raise ConfigError(f'a capsule must be a Capsule or (name, start point, end point, '
                      f'radius_m), got {given!r}')


def checked_capsules(what: str, capsules: Any, *, required: bool) -> tuple[Capsule, ...]:
    """Return the capsules given as :class:`Capsule` tuples, checked.

    Args:
        what: the barrier, for the messages (e.g. "capsule barrier 'capsules'").
        capsules: a sequence of Capsules or (name, start point, end point, radius_m).
        required: whether an empty sequence is refused.

    Raises:
        ConfigError: not a sequence of capsules, none when required, or a name used twice.
    """
    if isinstance(capsules, (str, Capsule)):
        raise ConfigError(f'{what}: capsules must be a sequence of capsules, got '
                          f'{capsules!r}')
    checked = tuple(_as_capsule(c) for c in capsules)
    if required and not checked:
        raise ConfigError(f'{what} needs at least one capsule')
    names = [c.name for c in checked]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f'{what}: capsule names must be unique, {", ".join(twice)} used '
                          f'twice')
    return checked


def capsule_ends(what: str, capsules: Sequence[Capsule], robot: RobotModel
                 ) -> tuple[list[int], list[int]]:
    """Return the control-point indices of the capsules' starts and ends on this robot.

    Raises:
        ConfigError: a capsule names a control point the robot does not have.
    """
    points = [p.name for p in robot.control_points]
    index = {name: i for i, name in enumerate(points)}
    unknown = [(c.name, end) for c in capsules for end in (c.start, c.end)
               if end not in index]
    if unknown:
        listed = ', '.join(f'{end!r} (capsule {capsule!r})' for capsule, end in unknown)
        raise ConfigError(f'{what} names unknown control points {listed}; the robot has: '
                          f'{", ".join(points) or "none"}')
    return [index[c.start] for c in capsules], [index[c.end] for c in capsules]


def capsule_end_indices(what: str, capsules: Sequence[Capsule], robot: RobotModel
                        ) -> np.ndarray:
    """Return :func:`capsule_ends` as one (L, 2) int array: start, end per capsule.

    Raises:
        ConfigError: a capsule names a control point the robot does not have.
    """
    start, end = capsule_ends(what, capsules, robot)
    return np.array([start, end], dtype=np.intp).T.reshape(-1, 2)


@dataclass(frozen=True)
class _Bound:
    """What :meth:`CapsuleBarrier.bind` resolves: indices, radii and the filter's numbers."""

    ends: np.ndarray          # (2L,) start and end control-point indices, start first
    interleaved: np.ndarray   # (2L,) start_0, end_0, start_1, end_1, ...: (L, 6, n) Jacobians
    clearance: np.ndarray     # (L, 1) capsule radius + obstacle radius + margin, m
    a_max: float
    obstacle_radius_m: float
    margin_m: float


class BoundToFilter:
    """What a barrier bound to a filter config (``bind``) reports of it: a mixin.

    The class sets ``_bound`` (None until bound; then an object with ``a_max``,
    ``margin_m`` and ``obstacle_radius_m``), ``name`` and ``KIND`` (its label in messages).
    """

    KIND = 'barrier'
    _bound: Any
    name: str

    @property
    def bound(self) -> bool:
        """Tell whether :meth:`bind` has made this barrier ready for :meth:`rows`."""
        return self._bound is not None

    @property
    def a_max(self) -> float | None:
        """The braking deceleration of eq. (17) taken from the filter config, m/s²."""
        return None if self._bound is None else self._bound.a_max

    @property
    def margin_m(self) -> float | None:
        """The filter's safety margin included in d, m (None before :meth:`bind`)."""
        return None if self._bound is None else self._bound.margin_m

    @property
    def obstacle_radius_m(self) -> float | None:
        """The filter's obstacle radius, the floor of every obstacle radius, m."""
        return None if self._bound is None else self._bound.obstacle_radius_m

    def _state(self) -> Any:
        if self._bound is None:
            raise ConfigError(f'{self.KIND} {self.name!r} is not bound to a robot: pass it '
                              f'to an ArmSafetyFilter, or use bind(robot, config)')
        return self._bound


@dataclass(frozen=True, eq=False)
class CapsuleBarrier(BoundToFilter):
    """Eq. (17) of every link capsule against every tracked obstacle point.

    Follows :class:`~cbf_safety.core.arm_barriers.ArmBarrier`: pass it to
    ``ArmSafetyFilter(..., barriers=[CapsuleBarrier(...)])``, which binds it (resolves the
    control-point names on its robot and takes a_max, obstacle_radius and safety_margin
    from its config) and stacks its rows after the obstacle barrier's. For capsule l with
    radius r_l and obstacle point j with radius R_j = max(``ObstacleSet.radii[j]``,
    obstacle_radius) (obstacle_radius when the set has no radii):

        d = ρ_jl − r_l − R_j − safety_margin,

    ρ_jl the distance of the point to the capsule's segment; ḋ, ∂d̈/∂q̈ and d̈ at q̈ = 0 as
    derived in the module docstring, then :func:`~cbf_safety.core.arm_barriers.
    distance_velocity_rows` (escape rows included). Row r = j·L + l for obstacle j and
    capsule l (L capsules, in the order given); ``ArmCommand.cell_barrier[name]`` has h in
    that order, with the margin (as the filter constrains it).

    Example::

        CapsuleBarrier((('upper_arm', 'shoulder', 'elbow', 0.12),
                        Capsule('forearm', 'elbow', 'wrist', 0.10)), name='capsules')

    Attributes:
        capsules: the capsules, each a :class:`Capsule` or a tuple (name, start point, end
            point, radius_m); stored as Capsules.
        name: label of the barrier (its key in ``ArmCommand.cell_barrier``).
    """

    KIND = 'capsule barrier'

    capsules: Sequence[Capsule | tuple[str, str, str, float]]
    name: str = 'capsules'
    _bound: _Bound | None = field(default=None, init=False, repr=False)
    _buffers: dict[int, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f'capsule barrier name must be a non-empty string, got '
                              f'{self.name!r}')
        capsules = checked_capsules(f'capsule barrier {self.name!r}', self.capsules,
                                    required=True)
        object.__setattr__(self, 'capsules', capsules)

    def bind(self, robot: RobotModel, config: ArmSafetyFilterConfig) -> CapsuleBarrier:
        """Return a copy bound to this robot's control points and the filter's config.

        Raises:
            ConfigError: a capsule names a control point the robot does not have.
        """
        start, end = capsule_ends(f'capsule barrier {self.name!r}', self.capsules, robot)
        margin = float(config.safety_margin)
        obstacle_radius = float(config.obstacle_radius)
        radii = np.array([c.radius_m for c in self.capsules])
        bound = _Bound(ends=_frozen(np.array(start + end, dtype=np.intp)),
                       interleaved=_frozen(np.array(start + end, dtype=np.intp).reshape(
                           2, -1).T.reshape(-1).copy()),
                       clearance=_frozen((radii + obstacle_radius + margin)[:, None]),
                       a_max=float(config.a_max), obstacle_radius_m=obstacle_radius,
                       margin_m=margin)
        copy = replace(self)
        object.__setattr__(copy, '_bound', bound)
        return copy

    def max_rows(self, obstacle_count: int) -> int:
        """Return L·N: one row per capsule and obstacle point."""
        return len(self.capsules) * int(obstacle_count)

    def distance_rates(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return d (L·N,) m, ḋ m/s, ∂d̈/∂q̈ (L·N, n) and d̈ at q̈ = 0 m/s², row j·L + l.

        d includes the filter's safety margin (add ``margin_m`` back for the true surface
        distance).
        """
        state = self._state()
        count = obstacles.count
        capsules = len(self.capsules)
        n = snapshot.jacobians.shape[2]
        if not count:
            return np.zeros(0), np.zeros(0), np.zeros((0, n)), np.zeros(0)
        # Both ends of every capsule, component-major (quantity, x/y/z, 2L): position,
        # velocity, J̇q̇; then a and u = b − a as (3, 3, L, 1), the obstacles as (3, 3, 1, N):
        # every pair (L, N), the obstacles along the inner axis (the longer one, usually).
        robot = np.array((snapshot.positions.T, snapshot.point_velocities().T,
                          snapshot.jdot_qdot.T))[:, :, state.ends, None]
        side_a = robot[:, :, :capsules]
        span = robot[:, :, capsules:] - side_a
        obstacle = np.array((obstacles.positions.T, obstacles.velocities.T,
                             obstacles.accelerations.T), dtype=float)[:, :, None, :]
        rho, d_dot, drift, s, _, normal = segment_point_rates(side_a, span, obstacle)
        d = rho - state.clearance
        radii = obstacles.radii
        if radii is not None:
            extra = np.asarray(radii, dtype=float) - state.obstacle_radius_m
            if np.logical_or.reduce(extra > 0.0, None):
                d -= np.maximum(extra, 0.0)
        # ∂d̈/∂q̈ = ((1 − s)n)ᵀJ_a + (s n)ᵀJ_b: L stacked (N, 6) @ (6, n) products of the
        # coefficients [(1 − s)n, s n] (a reused buffer) and each capsule's [J_a; J_b].
        coefficients = self._buffers.get(count)
        if coefficients is None:
            coefficients = self._buffers[count] = np.empty((capsules, count, 6))
        normal_t = normal.transpose(1, 2, 0)                                # (L, N, 3)
        np.multiply(normal_t, s[:, :, None], out=coefficients[:, :, 3:])
        np.subtract(normal_t, coefficients[:, :, 3:], out=coefficients[:, :, :3])
        jacobians = np.take(snapshot.jacobians, state.interleaved, axis=0).reshape(
            capsules, 1, 6, n)
        gain = fixed_order_gain(coefficients, jacobians)                  # (L, N, n)
        gain = gain.transpose(1, 0, 2).reshape(count * capsules, n)
        # (L, N) -> rows j·L + l.
        return d.T.reshape(-1), d_dot.T.reshape(-1), gain, drift.T.reshape(-1)

    def rows(self, snapshot: KinematicsSnapshot, obstacles: ObstacleSet) -> BarrierRows:
        """Return the eq. (17) rows of every capsule/obstacle pair (row j·L + l)."""
        d, d_dot, gain, drift = self.distance_rates(snapshot, obstacles)
        if not d.shape[0]:  # no obstacle point: no row
            return BarrierRows(d, gain, drift, d, escape_lg=gain, escape_lf=drift)
        return distance_velocity_rows(d, d_dot, gain, drift, self._state().a_max)


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array
