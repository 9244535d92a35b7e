"""Control Barrier Functions and their QP rows: eqs. (5), (6)-(7), (9)-(11), (14)-(15), (17).

Every barrier returns :class:`BarrierRows`: the barrier values ``h`` and the affine form of
their time derivative in the QP's decision variable ``u``,

    ḣ = lf + lg · u,

so that the CBF condition of eq. (2) with α(h) = γh, ``ḣ ≥ −γh``, is the row ``lg · u ≥ −γh − lf``
(``A u ≥ b``). ``lf`` holds everything that does not depend on ``u``: the drift and, for a moving
obstacle, the explicit time derivative ∂h/∂t. Adding a barrier never touches the solver: the
filter only stacks rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import nonnegative, positive

# Below this centre distance (m) the direction between two points is taken as +z.
_MIN_SEPARATION_M = 1e-9


@dataclass(frozen=True)
class BarrierRows:
    """Barrier values and the affine time derivative ḣ = lf + lg·u of k barriers.

    Attributes:
        h: (k,) barrier values; h ≥ 0 is safe.
        lg: (k, n) derivative of ḣ with respect to the input u.
        lf: (k,) the part of ḣ independent of u (drift and ∂h/∂t).
        distance: (k,) signed distance in m where the barrier has one (surface to surface),
            else None. Reported only; never used in the constraint.
        escape_lg, escape_lf: (k, n) and (k,), where the barrier has them: the affine form
            d̈ = escape_lf + escape_lg·u of the separating acceleration, which the filter's
            relaxed QP maximises for barriers already violated (see
            :class:`DistanceVelocityBarrier`); else None.
    """

    h: np.ndarray
    lg: np.ndarray
    lf: np.ndarray
    distance: np.ndarray | None = None
    escape_lg: np.ndarray | None = None
    escape_lf: np.ndarray | None = None

    @property
    def count(self) -> int:
        """Number of barrier rows k."""
        return int(self.h.shape[0])

    def hdot(self, u: ArrayLike) -> np.ndarray:
        """Return ḣ = lf + lg·u for an input u."""
        return self.lf + self.lg @ np.asarray(u, dtype=float)

    def constraint(self, gamma: float | ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Return (A, b) of the CBF rows A u ≥ b for ḣ ≥ −γh (eq. (3) with α(h) = γh)."""
        return self.lg, -np.asarray(gamma, dtype=float) * self.h - self.lf

    @staticmethod
    def stack(rows: Sequence[BarrierRows], n: int) -> BarrierRows:
        """Stack several row blocks (all for the same n inputs) into one."""
        blocks = [r for r in rows if r.count]
        if not blocks:
            return BarrierRows(np.zeros(0), np.zeros((0, n)), np.zeros(0), np.zeros(0))
        distances = [r.distance if r.distance is not None else np.full(r.count, np.nan)
                     for r in blocks]
        return BarrierRows(np.concatenate([r.h for r in blocks]),
                           np.vstack([r.lg for r in blocks]),
                           np.concatenate([r.lf for r in blocks]),
                           np.concatenate(distances))


@dataclass(frozen=True)
class DoubleIntegratorBarrier:
    """The four barriers of eq. (5) for the double integrator ṗ = v, v̇ = u (Section III-A).

    h1 and h2 are the stopping curves of Fig. 2 (the position from which braking at u_m, resp.
    u_M, stops exactly at p_M, resp. p_m); h3, h4 bound the velocity. The input u is the
    acceleration (m/s²), so each row has one column.
    """

    p_min: float
    p_max: float
    v_min: float
    v_max: float
    u_min: float
    u_max: float

    def __post_init__(self) -> None:
        if not (self.p_min < self.p_max and self.v_min < 0.0 < self.v_max
                and self.u_min < 0.0 < self.u_max):
            raise ConfigError(
                'double integrator bounds need p_min < p_max, v_min < 0 < v_max and '
                f'u_min < 0 < u_max; got p=({self.p_min}, {self.p_max}), '
                f'v=({self.v_min}, {self.v_max}), u=({self.u_min}, {self.u_max})')

    def rows(self, p: float, v: float) -> BarrierRows:
        """Return h1..h4 of eq. (5) and ḣ = lf + lg·u at the state (p m, v m/s)."""
        p, v = float(p), float(v)
        if v > 0.0:
            h1 = self.p_max - p + v * v / (2.0 * self.u_min)
            lf1, lg1 = -v, v / self.u_min
            h2, lf2, lg2 = p - self.p_min, v, 0.0
        else:
            h1, lf1, lg1 = self.p_max - p, -v, 0.0
            h2 = p - self.p_min - v * v / (2.0 * self.u_max)
            lf2, lg2 = v, -v / self.u_max
        h = np.array([h1, h2, self.v_max - v, v - self.v_min])
        lg = np.array([[lg1], [lg2], [-1.0], [1.0]])
        lf = np.array([lf1, lf2, 0.0, 0.0])
        return BarrierRows(h, lg, lf)


@dataclass(frozen=True)
class SphereBarrier:
    """Squared-distance barrier of a point against a moving sphere, eqs. (9)-(11).

    h = ‖p − p_obs‖² − r², with r the sum of the obstacle's and the point's radii (R + R_w).
    For a velocity input (ṗ = J u, Section IV-B): ḣ = J_h u − 2(p − p_obs)ᵀ v_obs with
    J_h = 2(p − p_obs)ᵀ J of eq. (11); the second term is ∂h/∂t of a moving obstacle.
    """

    radius_m: float

    def __post_init__(self) -> None:
        nonnegative('radius_m', self.radius_m)

    def rows(self, position: ArrayLike, jacobian: ArrayLike, obstacle_position: ArrayLike,
             obstacle_velocity: ArrayLike | None = None) -> BarrierRows:
        """Return the rows of k point/obstacle pairs.

        Args:
            position: (3,) or (k, 3) point positions p, m.
            jacobian: (3, n) or (k, 3, n) translational Jacobians ∂p/∂q.
            obstacle_position: (3,) or (k, 3) obstacle centres p_obs, m.
            obstacle_velocity: like obstacle_position, m/s; None for a static obstacle.
        """
        p = np.atleast_2d(np.asarray(position, dtype=float))
        jac = np.asarray(jacobian, dtype=float)
        jac = jac[None] if jac.ndim == 2 else jac
        offset = p - np.atleast_2d(np.asarray(obstacle_position, dtype=float))
        dist2 = np.einsum('ki,ki->k', offset, offset)
        h = dist2 - self.radius_m ** 2
        lg = 2.0 * np.einsum('ki,kin->kn', offset, jac)
        if obstacle_velocity is None:
            lf = np.zeros_like(h)
        else:
            v_obs = np.atleast_2d(np.asarray(obstacle_velocity, dtype=float))
            lf = -2.0 * np.einsum('ki,ki->k', offset, v_obs)
        return BarrierRows(h, lg, lf, np.sqrt(dist2) - self.radius_m)


@dataclass(frozen=True)
class CircleBarrier:
    """Eq. (6)-(7): a single integrator ẋ = u kept outside a disk (or ball) of radius R.

    h = ‖x − x_obs‖² − R², ḣ = 2(x − x_obs)ᵀ(u − ẋ_obs): eq. (9) with J = I.
    """

    radius_m: float

    def __post_init__(self) -> None:
        nonnegative('radius_m', self.radius_m)

    def rows(self, x: ArrayLike, obstacle_position: ArrayLike,
             obstacle_velocity: ArrayLike | None = None) -> BarrierRows:
        """Return the row of eq. (7) at position x (m) for an obstacle at x_obs (m)."""
        x = np.asarray(x, dtype=float)
        return SphereBarrier(self.radius_m).rows(x, np.eye(x.shape[-1]), obstacle_position,
                                                 obstacle_velocity)


@dataclass(frozen=True)
class DistanceVelocityBarrier:
    """The distance-velocity barrier h(d, ḋ) of eq. (17), for an acceleration input q̈.

    d is the surface distance between a control-point sphere and an obstacle sphere (centre
    distance minus the radii), ḋ its rate. h = d when they separate (ḋ > 0), else
    h = d − ḋ²/(2 a_max): the distance left after braking at a_max (Fig. 12). With the
    second-order kinematics of eq. (16), p̈ = J q̈ + J̇q̇, and the obstacle's acceleration a_obs,

        d̈ = n̂ᵀ(J q̈ + J̇q̇ − a_obs) + (‖w‖² − ḋ²)/ρ,

    where ρ is the centre distance, n̂ the unit vector from obstacle to point and w the
    relative velocity; ḣ = ḋ (ḋ > 0) or ḣ = ḋ − ḋ d̈ / a_max. h is C¹ across ḋ = 0.
    ``radius_m`` (sum of the two radii) may be one value per row, for stacked pairs.

    The input's influence on ḣ, −(ḋ/a_max) n̂ᵀJ, vanishes as ḋ → 0 and is zero while
    separating: once noise or delay has pushed h below 0, no q̈ can meet ḣ ≥ −γh > 0 near
    ḋ = 0. The rows therefore also carry d̈ itself (``escape_lg``, ``escape_lf``), so the
    filter's fallback can accelerate the point away instead (d̈ ≥ a_max, softened).
    """

    a_max: float
    radius_m: float | np.ndarray

    def __post_init__(self) -> None:
        positive('a_max', self.a_max)
        radius = np.asarray(self.radius_m, dtype=float)
        if radius.ndim > 1 or not np.all(np.isfinite(radius)) or np.any(radius < 0.0):
            raise ConfigError(f'radius_m must be finite and >= 0 (a scalar or one per row), '
                              f'got {self.radius_m!r}')
        object.__setattr__(self, 'radius_m', radius if radius.ndim else float(radius))

    def rows(self, position: ArrayLike, velocity: ArrayLike, jacobian: ArrayLike,
             jdot_qdot: ArrayLike, obstacle_position: ArrayLike, obstacle_velocity: ArrayLike,
             obstacle_acceleration: ArrayLike | None = None) -> BarrierRows:
        """Return the rows of k point/obstacle pairs (arrays stacked along the first axis).

        Args:
            position: (k, 3) control-point positions p, m.
            velocity: (k, 3) their velocities ṗ = J q̇, m/s.
            jacobian: (k, 3, n) translational Jacobians J.
            jdot_qdot: (k, 3) J̇q̇, m/s².
            obstacle_position: (k, 3) obstacle centres, m.
            obstacle_velocity: (k, 3) m/s.
            obstacle_acceleration: (k, 3) m/s²; None for zero.
        """
        p = np.atleast_2d(np.asarray(position, dtype=float))
        jac = np.asarray(jacobian, dtype=float)
        jac = jac[None] if jac.ndim == 2 else jac
        offset = p - np.atleast_2d(np.asarray(obstacle_position, dtype=float))
        w = (np.atleast_2d(np.asarray(velocity, dtype=float))
             - np.atleast_2d(np.asarray(obstacle_velocity, dtype=float)))
        drift = np.atleast_2d(np.asarray(jdot_qdot, dtype=float))
        if obstacle_acceleration is not None:
            drift = drift - np.atleast_2d(np.asarray(obstacle_acceleration, dtype=float))
        rho = np.sqrt(np.einsum('ki,ki->k', offset, offset))
        close = rho < _MIN_SEPARATION_M
        safe_rho = np.where(close, 1.0, rho)
        normal = np.where(close[:, None], np.array([0.0, 0.0, 1.0]), offset / safe_rho[:, None])
        d = rho - self.radius_m
        d_dot = np.einsum('ki,ki->k', normal, w)
        curvature = np.where(close, 0.0, (np.einsum('ki,ki->k', w, w) - d_dot ** 2) / safe_rho)
        d_ddot_drift = np.einsum('ki,ki->k', normal, drift) + curvature
        d_ddot_gain = np.einsum('ki,kin->kn', normal, jac)
        approaching = d_dot <= 0.0
        scale = np.where(approaching, -d_dot / self.a_max, 0.0)
        h = np.where(approaching, d - d_dot ** 2 / (2.0 * self.a_max), d)
        lf = d_dot + scale * d_ddot_drift
        lg = scale[:, None] * d_ddot_gain
        return BarrierRows(h, lg, lf, d, escape_lg=d_ddot_gain, escape_lf=d_ddot_drift)

    def pair_rows(self, positions: np.ndarray, velocities: np.ndarray, jacobians: np.ndarray,
                  jdot_qdot: np.ndarray, obstacle_positions: np.ndarray,
                  obstacle_velocities: np.ndarray,
                  obstacle_accelerations: np.ndarray | None = None,
                  obstacle_radii_m: np.ndarray | None = None) -> BarrierRows:
        """Return the rows of every pair of k points and N obstacles, row r = j·k + i.

        The same rows as :meth:`rows` on the points tiled N times and the obstacles each
        repeated k times (``radius_m`` then has one value per row, or one per point, or is a
        scalar), computed without tiling: the control cycle's fast path. Inputs must be
        float arrays of the shapes below (not checked, not copied).

        Args:
            positions: (k, 3) control-point positions p, m.
            velocities: (k, 3) their velocities ṗ = J q̇, m/s.
            jacobians: (k, 3, n) translational Jacobians J.
            jdot_qdot: (k, 3) J̇q̇, m/s².
            obstacle_positions: (N, 3) obstacle centres, m.
            obstacle_velocities: (N, 3) m/s.
            obstacle_accelerations: (N, 3) m/s²; None for zero.
            obstacle_radii_m: (N,) radius of each obstacle added to ``radius_m`` for its k
                rows, m; None for none (``radius_m`` then holds the obstacle's radius).
        """
        k, count = positions.shape[0], obstacle_positions.shape[0]
        # Component-major arrays (quantity, x/y/z, N, k): a dot product over x, y, z is then
        # a product and one sum over axis 1 of (N, k) planes (reducing a length-3 last axis
        # is several times slower in numpy), and each numpy call does it for several
        # quantities at once. Relative position, velocity and drift of every pair: one
        # broadcast subtraction of the points' (3, 3, 1, k) and the obstacles' (3, 3, N, 1).
        robot = np.array((positions.T, velocities.T, jdot_qdot.T))[:, :, None, :]
        if obstacle_accelerations is None:
            obstacle_accelerations = np.zeros_like(obstacle_positions)
        obstacle = np.array((obstacle_positions.T, obstacle_velocities.T,
                             obstacle_accelerations.T))[:, :, :, None]
        relative = robot - obstacle                                         # (3, 3, N, k)
        offset = relative[0]
        squares = _sum3(np.multiply(relative[:2], relative[:2]))          # ρ², ‖w‖²
        rho = np.sqrt(squares[0])                                           # (N, k)
        close = None
        if np.minimum.reduce(rho, None) < _MIN_SEPARATION_M:  # coincident centres: +z (rare)
            close = rho < _MIN_SEPARATION_M
            safe_rho = np.where(close, 1.0, rho)
            normal = offset / safe_rho
            normal[:, close] = np.array([0.0, 0.0, 1.0])[:, None]
        else:
            safe_rho = rho
            normal = offset / rho
        # n̂·w = ḋ and n̂·(p̈ − a_obs) at q̈ = 0, in one product and one sum.
        rates = _sum3(np.multiply(normal, relative[1:]))                  # (2, N, k)
        d_dot = rates[0]
        curvature = squares[1] - d_dot * d_dot
        curvature /= safe_rho
        if close is not None:
            curvature[close] = 0.0
        d_ddot_drift = curvature
        d_ddot_drift += rates[1]
        radius = self.radius_m  # a float or a 1-D array (__post_init__)
        if isinstance(radius, np.ndarray) and radius.size == k * count:
            radius = radius.reshape(count, k)
        d = rho - radius
        if obstacle_radii_m is not None:
            d -= obstacle_radii_m.reshape(count, 1)
        n = jacobians.shape[2]
        # n̂ᵀJ of every pair as k stacked (N, 3) @ (3, n) products, then in row order j·k + i.
        d_ddot_gain = np.matmul(normal.transpose(2, 1, 0), jacobians).transpose(
            1, 0, 2).reshape(count * k, n)
        # ḋ ≤ 0 (approaching): h = d − ḋ²/(2a_max), scale = −ḋ/a_max; else h = d, scale = 0.
        scale = np.minimum(d_dot, 0.0)
        scale *= -1.0 / self.a_max
        h = d_dot * scale
        h *= 0.5
        h += d
        lf = scale * d_ddot_drift
        lf += d_dot
        lg = scale.reshape(-1, 1) * d_ddot_gain
        return BarrierRows(h.reshape(-1), lg, lf.reshape(-1), d.reshape(-1),
                           escape_lg=d_ddot_gain, escape_lf=d_ddot_drift.reshape(-1))


def _sum3(x: np.ndarray) -> np.ndarray:
    """Return the sum over axis 1 (x, y, z) of a (quantity, 3, ...) array."""
    return np.add.reduce(x, 1)


@dataclass(frozen=True)
class EnergyBarrier:
    """The energy-based barrier of eqs. (14)-(15), for a desired joint velocity input q̇_d.

    h_D = −½ q̇ᵀD(q)q̇ + γ_e h(q) ≥ 0 with a kinematic barrier h(q) (e.g. eq. (9)). The embedded
    velocity loop applies τ = −K_vel(q̇ − q̇_d) (+ G(q) when it compensates gravity), so with
    the skew symmetry of Ḋ − 2C,

        ḣ_D = γ_e (J_h q̇ + ∂h/∂t) + q̇ᵀK_vel q̇ − q̇ᵀK_vel q̇_d + G(q)ᵀq̇,

    the last term only when gravity is not compensated (it cancels otherwise).
    """

    gamma_e: float
    k_vel: np.ndarray
    gravity_compensated: bool = False

    def __post_init__(self) -> None:
        positive('gamma_e', self.gamma_e)
        k = np.asarray(self.k_vel, dtype=float)
        if k.ndim == 1:
            k = np.diag(k)
        if k.ndim != 2 or k.shape[0] != k.shape[1] or not np.all(np.isfinite(k)):
            raise ConfigError(f'k_vel must be a finite (n,) or (n, n) gain, got shape {k.shape}')
        if np.any(np.linalg.eigvalsh(0.5 * (k + k.T)) <= 0.0):
            raise ConfigError('k_vel must be positive definite')
        object.__setattr__(self, 'k_vel', k)

    def rows(self, kinematic: BarrierRows, qdot: ArrayLike, inertia: ArrayLike,
             gravity: ArrayLike | None = None) -> BarrierRows:
        """Return the rows of eq. (15) built on velocity-level kinematic barrier rows.

        Args:
            kinematic: rows of h(q) for the input q̇ (lg = J_h, lf = ∂h/∂t), e.g. from
                :meth:`SphereBarrier.rows`.
            qdot: (n,) joint velocity q̇, rad/s.
            inertia: (n, n) D(q), kg m².
            gravity: (n,) G(q), N m; needed unless gravity is compensated.
        """
        qd = np.asarray(qdot, dtype=float)
        kinetic = 0.5 * qd @ np.asarray(inertia, dtype=float) @ qd
        h = -kinetic + self.gamma_e * kinematic.h
        drift = qd @ self.k_vel @ qd
        if not self.gravity_compensated:
            if gravity is None:
                raise ConfigError('gravity G(q) is required when gravity is not compensated')
            drift += float(np.asarray(gravity, dtype=float) @ qd)
        lf = self.gamma_e * kinematic.hdot(qd) + drift
        lg = np.tile(-(qd @ self.k_vel), (kinematic.count, 1))
        return BarrierRows(h, lg, lf, kinematic.distance)
