"""The experiment's safety filter, eq. (18): joint accelerations for an arm near obstacles.

Every control cycle:

    q̈* = argmin ‖W(u_des − J q̈ − J̇q̇)‖² + λ‖q̈ + k_d q̇‖²
         s.t. ḣ_ij ≥ −γ h_ij  for every control point i and obstacle j   (eq. (17) barrier)
              ḣ_b ≥ −γ h_b    for the rows of every extra barrier b (a table, a wall, a box)
              |q̇ + q̈ Δt| ≤ q̇_max,  |q̈| ≤ q̈_max                          (joint limits)

with J, J̇q̇ of the task frame (eq. (16)), W weighting position against orientation, and a
small λ that keeps the Hessian positive definite near singularities
(:meth:`ArmSafetyFilter.step`); or, for a joint-space nominal q̈_des, the cost ‖q̈ − q̈_des‖²,
eq. (18) with J = I (:meth:`ArmSafetyFilter.step_joint`). The barriers follow the
:class:`~cbf_safety.core.arm_barriers.ArmBarrier` protocol: the obstacle barrier is always
there, built from the config; extra ones (a table, a wall, a keep-out box) are given as
``barriers=``. The result is integrated into the position command (Section VII-A):
q̇ ← q̇ + q̈Δt, q ← q + q̇Δt + ½q̈Δt².
The command chain (integrator) is the filter's own state; the kinematics and barriers are
evaluated at the *planning* state, which is the predicted state at the time the command
takes effect (Section VII-B) or, without the predictor, the measured one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.arm_barriers import ArmBarrier, ObstacleBarrier
from cbf_safety.core.barriers import BarrierRows
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import fields_nonnegative, fields_positive, shown
from cbf_safety.core.robot_model import KinematicsSnapshot, RobotModel
from cbf_safety.core.safety_filter import (FilterResult, FilterStatus, SafetyFilterQP,
                                           SafetyFilterSettings, _lowest)


#: The relaxed QP asks a violated pair for d̈ ≥ ESCAPE_FACTOR·a_max (soft: "as hard as possible").
ESCAPE_FACTOR = 3.0

#: ``ArmCommand.cell_barrier`` of a filter without extra barriers (one shared, read-only).
NO_CELL_BARRIERS: Mapping[str, np.ndarray] = MappingProxyType({})


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacle points (positions, velocities, accelerations), all (N, 3), SI, world frame.

    ``radii``: (N,) each point's sphere radius, m, or None: every point has the filter's
    ``obstacle_radius`` (which is also the floor of a given radius).

    ``segments``: (M, 2) int, a person's limbs as capsules between two of the points: row
    (i, j) is the segment from point i to point j (a forearm from the elbow keypoint to the
    wrist's), or None: no limbs. ``segment_radii``: (M,) each limb's radius around its
    segment, m, floored at ``obstacle_radius`` as ``radii`` are, or None: every limb has
    ``obstacle_radius``. Only :class:`~cbf_safety.core.limb_barrier.LimbBarrier` reads the
    segments; the points themselves stay spheres for every barrier.
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    radii: np.ndarray | None = None
    segments: np.ndarray | None = None
    segment_radii: np.ndarray | None = None

    @staticmethod
    def empty() -> 'ObstacleSet':
        """No obstacle."""
        return ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))

    @property
    def count(self) -> int:
        """Number of obstacle points N."""
        return int(self.positions.shape[0])

    @property
    def segment_count(self) -> int:
        """Number of limbs M (rows of ``segments``; 0 without them)."""
        return 0 if self.segments is None else int(np.shape(self.segments)[0])


def _per_joint(name: str, value: float | ArrayLike, n: int) -> np.ndarray:
    given = np.asarray(value, dtype=float)
    if given.size not in (1, n):
        raise ConfigError(f'{name} needs one value or {n} (one per joint), got {given.size}')
    array = np.broadcast_to(given.reshape(-1), (n,)).copy()
    if not np.all(np.isfinite(array)) or np.any(array <= 0.0):
        raise ConfigError(f'{name} must be > 0 (a scalar or {n} values), got {shown(value)}')
    return array


@dataclass(frozen=True)
class ArmSafetyFilterConfig:
    """Parameters of the eq. (18) filter (the ``safety_filter`` node's parameters).

    Attributes:
        gamma: class-K gain γ of ḣ ≥ −γh, 1/s.
        a_max: deceleration a_max in h(d, ḋ) of eq. (17), m/s².
        obstacle_radius: radius of the obstacle sphere, m.
        safety_margin: added to the radii inside the filter only, m (estimate noise near
            h ≈ 0 would otherwise turn the boundary into real contact).
        max_joint_velocity: q̇_max, rad/s (scalar or per joint).
        max_joint_acceleration: q̈_max, rad/s² (scalar or per joint).
        period_s: control period Δt, s.
        rotation_weight: weight of the orientation error against the position error, m²/rad².
        regularization: λ, relative weight of the joint-space term (keeps H definite).
        joint_damping: k_d of the joint-space term, 1/s.
    """

    gamma: float = 5.0
    a_max: float = 3.0
    obstacle_radius: float = 0.05
    safety_margin: float = 0.05
    max_joint_velocity: float | np.ndarray = 2.0
    max_joint_acceleration: float | np.ndarray = 8.0
    period_s: float = 0.008
    rotation_weight: float = 0.3
    regularization: float = 1e-3
    joint_damping: float = 2.0
    settings: SafetyFilterSettings = field(default_factory=SafetyFilterSettings)

    def __post_init__(self) -> None:
        fields_positive(self, ('gamma', 'a_max', 'period_s', 'rotation_weight',
                               'regularization'))
        fields_nonnegative(self, ('obstacle_radius', 'safety_margin', 'joint_damping'))


@dataclass(slots=True)  # not frozen: built every cycle, and a frozen __init__ costs 1 µs
class ArmCommand:
    """One cycle's output of the filter.

    Attributes:
        q: (n,) commanded joint positions, rad.
        v: (n,) commanded joint velocities, rad/s.
        acceleration: (n,) the filtered q̈*, rad/s².
        result: the QP's result (status, solve time, active rows).
        barrier: (k,) h of each control point against its nearest obstacle (with the
            margin, as the filter constrains it); +inf without obstacles.
        distance: (k,) surface distance of each control point to its nearest obstacle,
            without the margin, m; +inf without obstacles.
        step_time_s: wall time of the whole step (kinematics, rows, solve, integration), s.
        cell_barrier: h of every extra barrier (``ArmSafetyFilter(..., barriers=...)``) by
            its name, in that barrier's row order: for a PlaneBarrier or BoxBarrier one
            value per control point, with the margin (as the filter constrains it; m).
            Empty without extra barriers; NaN after :meth:`ArmSafetyFilter.brake`.
    """

    q: np.ndarray
    v: np.ndarray
    acceleration: np.ndarray
    result: FilterResult
    barrier: np.ndarray
    distance: np.ndarray
    step_time_s: float
    cell_barrier: Mapping[str, np.ndarray] = field(default_factory=dict)


class ArmSafetyFilter:
    """Eq. (18) on a :class:`RobotModel` with control points and a task frame.

    Args:
        robot: the arm, with control points and a task frame.
        config: the filter's parameters.
        q0: (n,) start of the command chain, rad.
        max_obstacles: obstacle points the QP is sized for (more grow it once).
        barriers: extra barriers of the cell (e.g. :class:`~cbf_safety.core.arm_barriers.
            PlaneBarrier`, :class:`~cbf_safety.core.arm_barriers.BoxBarrier`, or any
            :class:`~cbf_safety.core.arm_barriers.ArmBarrier`), each with its own name;
            their rows are stacked after the obstacle barrier's, which is always there.
    """

    def __init__(self, robot: RobotModel, config: ArmSafetyFilterConfig, q0: ArrayLike,
                 max_obstacles: int = 1, barriers: Sequence[ArmBarrier] = ()) -> None:
        if robot.task_frame is None or not robot.control_points:
            raise ConfigError('the arm filter needs a robot model with control points and a '
                              'task frame')
        self.robot = robot
        n = robot.n
        self.n = n
        self._radii = np.array([p.radius for p in robot.control_points])
        self._cell_given = _checked_barriers(barriers)
        self.configure(config)
        rows = len(robot.control_points) * max(max_obstacles, 1) + sum(
            int(barrier.max_rows(max_obstacles)) for barrier in self._cell)
        self.qp = SafetyFilterQP(n, rows, config.settings)
        self.q = np.array(q0, dtype=float).reshape(n)
        self.v = np.zeros(n)
        self._eye = np.eye(n)  # the Hessian of step_joint (read-only)
        self._eye.setflags(write=False)

    def check(self, config: ArmSafetyFilterConfig) -> tuple[np.ndarray, np.ndarray]:
        """Return the per-joint (q̇_max, q̈_max) of ``config``; raise ConfigError if unusable."""
        n = self.n
        return (_per_joint('max_joint_velocity', config.max_joint_velocity, n),
                _per_joint('max_joint_acceleration', config.max_joint_acceleration, n))

    def configure(self, config: ArmSafetyFilterConfig) -> None:
        """Apply new parameters (e.g. γ changed at run time); the state is kept."""
        # Validate everything before changing anything: a refused config leaves the old one.
        max_velocity, max_acceleration = self.check(config)
        obstacle_barrier = ObstacleBarrier.from_config(self.robot, config)
        cell = tuple(barrier.bind(self.robot, config) for barrier in self._cell_given)
        n = self.n
        self.config = config
        self.max_velocity, self.max_acceleration = max_velocity, max_acceleration
        self._weights = np.array([1.0, 1.0, 1.0] + [config.rotation_weight] * 3)
        self._obstacle_barrier = obstacle_barrier
        self._cell = cell
        # Constants of the hot path (step), derived once per configuration.
        self._dt = config.period_s
        self._inv_dt = 1.0 / config.period_s
        self._neg_max_acceleration = -self.max_acceleration
        self._velocity_rate_dt = -1.0  # the Δt of _velocity_rate (none yet)
        self._velocity_pair = np.array([-max_velocity, max_velocity])  # (2, n), rad/s
        self._velocity_rate = np.zeros((2, n))  # [−q̇_max; q̇_max]/Δt, rad/s², while Δt is
        # The task Hessian of step, rebuilt in place each cycle, and a view of its diagonal.
        self._hessian = np.zeros((n, n))
        self._hessian_diagonal = self._hessian.reshape(n * n)[::n + 1]

    @property
    def barriers(self) -> tuple[ArmBarrier, ...]:
        """The barriers the filter constrains, bound to its robot and config.

        The obstacle barrier first, then the extra ones in the order given.
        """
        return (self._obstacle_barrier,) + self._cell

    def reset(self, q: ArrayLike, v: ArrayLike | None = None) -> None:
        """Restart the command chain at (q, v) and drop the QP's warm start."""
        self.q = np.array(q, dtype=float).reshape(self.n)
        self.v = np.zeros(self.n) if v is None else np.array(v, dtype=float).reshape(self.n)
        self.qp.reset()

    def set_step(self, dt_s: float | None) -> None:
        """Use Δt = ``dt_s`` (None: the nominal period) for the next step or brake, s.

        The supervisor passes the time since the previous command, so the velocity a driver
        computes from two commands' stamps is the one the box of :meth:`acceleration_box`
        bounds, whatever the cycles' jitter.
        """
        dt = self.config.period_s if dt_s is None else float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'integration step must be > 0 s, got {dt_s!r}')
        self._dt, self._inv_dt = dt, 1.0 / dt

    def acceleration_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on q̈ from |q̈| ≤ q̈_max and |q̇ + q̈Δt| ≤ q̇_max at the chain's q̇.

        When q̇ is already beyond q̇_max (the limit was lowered at run time), the box
        collapses to the strongest deceleration the acceleration limit allows.
        """
        inv_dt = self._inv_dt
        if self._velocity_rate_dt != self._dt:
            np.multiply(self._velocity_pair, inv_dt, out=self._velocity_rate)
            self._velocity_rate_dt = self._dt
        # Both bounds at once: (±q̇_max − q̇)/Δt, then clipped to ±q̈_max. Where q̇ is beyond
        # q̇_max + q̈_max Δt both clip to the same bound, −sign(q̇) q̈_max: the strongest
        # deceleration (the box max(−q̈_max, ·) ≤ min(q̈_max, ·) would be empty there).
        box = self._velocity_rate - self.v * inv_dt
        np.maximum(box, self._neg_max_acceleration, out=box)
        np.minimum(box, self.max_acceleration, out=box)
        return box[0], box[1]

    def brake_acceleration(self) -> np.ndarray:
        """Return the strongest stop within the limits: q̈ = −q̇/Δt clipped to the box."""
        lower, upper = self.acceleration_box()
        return np.clip(-self.v * self._inv_dt, lower, upper)

    def step(self, plan_q: ArrayLike, plan_v: ArrayLike, obstacles: ObstacleSet,
             u_des: ArrayLike, dt_s: float | None = None) -> ArmCommand:
        """Filter one cycle of a task-space nominal and advance the command chain.

        The cost of eq. (18), ‖W(u_des − J q̈ − J̇q̇)‖² + λ‖q̈ + k_d q̇‖², with J, J̇q̇ of the
        task frame; see :meth:`step_joint` for a joint-space nominal.

        Args:
            plan_q: (n,) joint positions at which the command will take effect, rad.
            plan_v: (n,) joint velocities there, rad/s.
            obstacles: obstacle points, predicted to the same time.
            u_des: (6,) desired task-frame acceleration [m/s²; rad/s²].
            dt_s: integration step Δt, s (None: the nominal period; see :meth:`set_step`).
        """
        start = time.perf_counter()
        cfg = self.config
        self.set_step(dt_s)
        snap = self.robot.snapshot_reused(plan_q, plan_v)
        # Task term of eq. (18): H = JᵀWJ + λI, g = −JᵀW(u_des − J̇q̇) + λ k_d q̇.
        jac = snap.task_jacobian
        weighted_t = jac.T * self._weights                     # (JᵀW), (n, 6)
        hessian = np.matmul(weighted_t, jac, out=self._hessian)
        # trace(H) from its diagonal as a list: a Python sum of n floats beats a reduction.
        trace = sum(self._hessian_diagonal.tolist())
        reg = cfg.regularization * max(trace / self.n, 1e-6)
        self._hessian_diagonal += reg
        residual = np.subtract(u_des, snap.task_jdot_qdot)
        gradient = weighted_t @ residual
        np.subtract((reg * cfg.joint_damping) * snap.v, gradient, out=gradient)
        return self._filter(start, snap, obstacles, hessian, gradient)

    def step_joint(self, plan_q: ArrayLike, plan_v: ArrayLike, obstacles: ObstacleSet,
                   qdd_des: ArrayLike, dt_s: float | None = None) -> ArmCommand:
        """Filter one cycle of a joint-space nominal and advance the command chain.

        The cost is ‖q̈ − q̈_des‖²: eq. (18) with J = I (and W = I, λ = 0), so the answer is
        q̈_des itself wherever no barrier or limit binds; the constraints are those of
        :meth:`step`. For a streamed joint target (MoveIt Servo, a trajectory controller),
        :class:`~cbf_safety.core.joint_nominal.JointTargetTracker` gives q̈_des.

        Args:
            plan_q: (n,) joint positions at which the command will take effect, rad.
            plan_v: (n,) joint velocities there, rad/s.
            obstacles: obstacle points, predicted to the same time.
            qdd_des: (n,) desired joint acceleration, rad/s².
            dt_s: integration step Δt, s (None: the nominal period; see :meth:`set_step`).
        """
        start = time.perf_counter()
        self.set_step(dt_s)
        snap = self.robot.snapshot_reused(plan_q, plan_v)
        # ½q̈ᵀq̈ − q̈_desᵀq̈: the cost halved, its constant dropped.
        gradient = -np.asarray(qdd_des, dtype=float).reshape(self.n)
        return self._filter(start, snap, obstacles, self._eye, gradient)

    def _filter(self, start: float, snap: KinematicsSnapshot, obstacles: ObstacleSet,
                hessian: np.ndarray, gradient: np.ndarray) -> ArmCommand:
        """Stack the barrier rows, solve the QP with the cost (H, g), integrate the chain."""
        cfg = self.config
        k, m = len(self._radii), obstacles.count
        lower, upper = self.acceleration_box()
        rows = None
        if m:
            # Eq. (17) for all k·m point/obstacle pairs at once, row r = j·k + i.
            rows = self._obstacle_barrier.rows(snap, obstacles)
            if m == 1:
                barrier, distance = rows.h, rows.distance + cfg.safety_margin
            else:
                barrier = rows.h.reshape(m, k).min(axis=0)
                distance = rows.distance.reshape(m, k).min(axis=0) + cfg.safety_margin
        else:
            barrier = np.full(k, np.inf)
            distance = np.full(k, np.inf)
        cell = NO_CELL_BARRIERS
        if self._cell:
            a_all, b_all, relaxed, cell = self._stacked_rows(snap, obstacles, rows)
        elif rows is not None:
            a_all = rows.lg
            b_all = rows.h * -cfg.gamma
            b_all -= rows.lf
            # Relaxed-QP rows: a pair already inside the margin (h < 0) asks for d̈ ≥ 3 a_max,
            # softened: to accelerate away as hard as the limits allow, since its own row
            # loses its grip near ḋ = 0. (Without such a pair they are the rows themselves.)
            relaxed = None
            if not _lowest(rows.h) >= 0.0:  # some h < 0 (or NaN)
                violated = rows.h < 0.0
                relaxed = (np.where(violated[:, None], rows.escape_lg, a_all),
                           np.where(violated, ESCAPE_FACTOR * cfg.a_max - rows.escape_lf, b_all))
        else:
            a_all, b_all = np.zeros((0, self.n)), np.zeros(0)
            relaxed = None
        result = self.qp.solve(hessian, gradient, a_all, b_all, lower, upper,
                               stop=self.brake_acceleration, relaxed_rows=relaxed)
        qdd = result.u
        dt = self._dt
        self.q = self.q + self.v * dt + (0.5 * dt * dt) * qdd
        self.v = self.v + qdd * dt
        return ArmCommand(self.q.copy(), self.v.copy(), qdd.copy(), result, barrier, distance,
                          time.perf_counter() - start, cell)

    def _stacked_rows(self, snap: KinematicsSnapshot, obstacles: ObstacleSet,
                      obstacle_rows: BarrierRows | None
                      ) -> tuple[np.ndarray, np.ndarray,
                                 tuple[np.ndarray, np.ndarray] | None, dict[str, np.ndarray]]:
        """Return (A, b), the relaxed rows and the extra barriers' h, obstacle rows first.

        A violated row (h < 0) of a barrier with escape rows becomes d̈ ≥ ESCAPE_FACTOR·a_max
        in the relaxed QP, as for the obstacle pairs; a barrier without them keeps its row.
        """
        cfg = self.config
        blocks = [] if obstacle_rows is None else [obstacle_rows]
        cell: dict[str, np.ndarray] = {}
        for extra in self._cell:
            block = extra.rows(snap, obstacles)
            blocks.append(block)
            cell[extra.name] = block.h
        h = np.concatenate([block.h for block in blocks])
        a_all = np.concatenate([block.lg for block in blocks])
        b_all = -cfg.gamma * h - np.concatenate([block.lf for block in blocks])
        violated = h < 0.0
        relaxed = None
        if violated.any():
            escape_a, escape_b, row = [], [], 0
            target = ESCAPE_FACTOR * cfg.a_max
            for block in blocks:
                end = row + block.count
                if block.escape_lg is None or block.escape_lf is None:
                    escape_a.append(a_all[row:end])
                    escape_b.append(b_all[row:end])
                else:
                    escape_a.append(block.escape_lg)
                    escape_b.append(target - block.escape_lf)
                row = end
            relaxed = (np.where(violated[:, None], np.concatenate(escape_a), a_all),
                       np.where(violated, np.concatenate(escape_b), b_all))
        return a_all, b_all, relaxed, cell

    def brake(self, dt_s: float | None = None, reason: str = 'stale data') -> ArmCommand:
        """Advance the chain with the strongest stop (no QP is trusted), Δt = ``dt_s``."""
        start = time.perf_counter()
        self.set_step(dt_s)
        qdd = self.brake_acceleration()
        dt = self._dt
        self.q = self.q + self.v * dt + 0.5 * qdd * dt * dt
        self.v = self.v + qdd * dt
        k = len(self._radii)
        result = FilterResult(u=qdd, status=FilterStatus.STOP, solve_time_s=0.0,
                              active_rows=np.zeros(0, dtype=int), slack=np.zeros(0),
                              max_violation=0.0, iterations=0, reason=reason)
        cell = NO_CELL_BARRIERS
        if self._cell:
            cell = {extra.name: np.full(extra.max_rows(0), np.nan) for extra in self._cell}
        return ArmCommand(self.q.copy(), self.v.copy(), qdd.copy(), result,
                          np.full(k, np.nan), np.full(k, np.nan), time.perf_counter() - start,
                          cell)


def _checked_barriers(barriers: Sequence[ArmBarrier]) -> tuple[ArmBarrier, ...]:
    """Return the extra barriers as a tuple, each an ArmBarrier with its own name.

    Raises:
        ConfigError: a barrier does not follow the protocol, or its name is empty or taken
            (by another barrier or the obstacle barrier).
    """
    if isinstance(barriers, ArmBarrier):  # one barrier given for a sequence of them
        barriers = (barriers,)
    given = tuple(barriers)
    names = {ObstacleBarrier.name}
    for barrier in given:
        if not isinstance(barrier, ArmBarrier):
            raise ConfigError(f'barriers must follow the ArmBarrier protocol (name, bind, '
                              f'max_rows, rows), got {barrier!r}')
        name = barrier.name
        if not isinstance(name, str) or not name or name in names:
            raise ConfigError(f'every barrier needs its own name (not {", ".join(sorted(names))}'
                              f'), got {name!r}')
        names.add(name)
    return given
