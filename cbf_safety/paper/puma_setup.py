"""The PUMA 560 wrist/obstacle scenario shared by Figs. 6-9 (Sections IV-B and VI).

The wrist centre p = F(q) of the PUMA 560 is kept outside a static spherical obstacle with the
barrier of eq. (9), h(q) = ‖p − p_obs‖² − (R + R_w)², whose Jacobian J_h = 2(p − p_obs)ᵀJ(q) is
eq. (11). The nominal command is a constant 1 rad/s on the base joint (Section IV-B), so without
the filter the wrist runs along a circle about the J1 axis straight through the obstacle.

Three simulations use it: the perfectly tracked single integrator q̇ = u of eq. (12)
(``puma_wrist``), the same QP driving the full Euler-Lagrange dynamics of eq. (13) through a P
velocity loop (``puma_dynamics``, Section VI-A), and the energy-based barrier of eqs. (14)-(15)
on the same dynamics (``energy``, Section VI-B). Units: rad, rad/s, m, s, N m s/rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from cbf_safety.core.barriers import BarrierRows, SphereBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.robot_model import ControlPoint, RobotModel
from cbf_safety.core.safety_filter import FilterResult, FilterStatus, SafetyFilterQP
from cbf_safety.core.simulated_robot import DynamicRobot
from cbf_safety.core.validation import fields_nonnegative, finite_vector

# Section IV-B: "Both R and R_w were set equal to 0.1 m".
OBSTACLE_RADIUS_M = 0.1
WRIST_RADIUS_M = 0.1
# Section IV-B: 1 rad/s at the base joint, zero at all the other joints.
U_DES = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
# Not given in the paper (our choice): the zero pose, whose wrist centre is at
# (0.4521, -0.1501, 0.4318) m, on a circle of radius 0.476 m about J1 at that height, and an
# obstacle centre the circle passes within 0.139 m of (< R + R_w = 0.2 m) after ~1.9 rad of J1.
Q0 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
OBSTACLE_CENTRE_M = (0.0, 0.55, 0.55)
# Our choice for the P velocity loop of Section VI (tau = -K_vel (qdot - qdot_d) [+ G(q)]):
# about 10 x diag D(q0), i.e. a ~10 rad/s loop bandwidth on every joint (D(q0) diagonal:
# 3.96, 4.46, 0.94, 0.19, 0.17, 0.19 kg m^2). A uniform gain (e.g. 30 on every joint) makes
# the wrist loops ~175 1/s fast: at a 1 kHz filter rate the sampled energy constraint (15)
# then chatters on joints 4-6 and h(q) dips below zero.
K_VEL = (40.0, 40.0, 10.0, 2.0, 2.0, 2.0)


@dataclass(frozen=True)
class PumaScenario:
    """Geometry, nominal command and timing of the PUMA 560 examples.

    Attributes:
        q0: Initial joint positions, rad.
        obstacle_centre_m: Obstacle centre p_obs in the base frame, m.
        obstacle_radius_m: Obstacle radius R of eq. (9), m.
        wrist_radius_m: Safety radius R_w around the wrist centre of eq. (9), m.
        u_des: Constant desired joint velocity q̇_des, rad/s.
        period_s: Filter period (and integration step of the kinematic model), s.
        duration_s: Simulated time, s.
        velocity_bound: Box |u_j| ≤ bound of the QP, rad/s (generous: the CBF row decides).
        k_vel: Diagonal gain K_vel of the P velocity loop, N m s/rad.
        gravity_compensation: Whether the velocity loop adds G(q) to its torque.
    """

    q0: tuple[float, ...] = Q0
    obstacle_centre_m: tuple[float, ...] = OBSTACLE_CENTRE_M
    obstacle_radius_m: float = OBSTACLE_RADIUS_M
    wrist_radius_m: float = WRIST_RADIUS_M
    u_des: tuple[float, ...] = U_DES
    period_s: float = 1e-3
    duration_s: float = 3.5
    velocity_bound: float = 10.0
    k_vel: tuple[float, ...] = K_VEL
    gravity_compensation: bool = True

    def __post_init__(self) -> None:
        finite_vector('q0', self.q0, 6, 'rad')
        finite_vector('u_des', self.u_des, 6)
        finite_vector('k_vel', self.k_vel, 6)
        finite_vector('obstacle_centre_m', self.obstacle_centre_m, 3, 'x, y, z in m')
        fields_nonnegative(self, ('obstacle_radius_m', 'wrist_radius_m'))
        for name in ('period_s', 'duration_s', 'velocity_bound'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ConfigError(f'{name} must be finite and > 0, got {value!r}')
        if np.any(np.asarray(self.k_vel) <= 0.0):
            raise ConfigError(f'k_vel must be > 0 on every joint, got {self.k_vel!r}')

    @property
    def radius_sum_m(self) -> float:
        """R + R_w of eq. (9), m."""
        return self.obstacle_radius_m + self.wrist_radius_m

    @property
    def steps(self) -> int:
        """Number of filter periods simulated."""
        return int(round(self.duration_s / self.period_s))

    def distance_from_barrier(self, h: float) -> float:
        """Surface distance d = √(h + (R + R_w)²) − (R + R_w) of Section IV-B, m."""
        r = self.radius_sum_m
        return float(np.sqrt(h + r * r) - r)

    def to_json(self) -> dict:
        """Return the scenario as plain JSON values (SI units)."""
        return {
            'q0_rad': list(self.q0),
            'obstacle_centre_m': list(self.obstacle_centre_m),
            'obstacle_radius_m': self.obstacle_radius_m,
            'wrist_radius_m': self.wrist_radius_m,
            'u_des_rad_s': list(self.u_des),
            'period_s': self.period_s,
            'duration_s': self.duration_s,
            'velocity_bound_rad_s': self.velocity_bound,
            'choices': 'q0 and the obstacle centre are ours (the paper gives neither)',
        }

    def dynamics_json(self) -> dict:
        """Return the velocity-loop settings of Section VI as plain JSON values."""
        law = 'tau = -K_vel (qdot - qdot_d)' + (' + G(q)' if self.gravity_compensation else '')
        return {'k_vel_nms_rad': list(self.k_vel),
                'gravity_compensation': self.gravity_compensation,
                'velocity_loop': law,
                'integration': f'semi-implicit Euler, step {self.period_s} s, command held '
                               'over each filter period'}


class WristScene:
    """The PUMA 560 model with its wrist control point, the barrier (9) and one QP (12).

    Args:
        scenario: The scenario; the default is the one of Figs. 6-9.
    """

    def __init__(self, scenario: PumaScenario | None = None) -> None:
        self.scenario = scenario or PumaScenario()
        s = self.scenario
        self.robot = RobotModel.bundled('puma560', control_points=[
            ControlPoint('wrist', 'wrist_center', np.zeros(3), s.wrist_radius_m)])
        self.n = self.robot.n
        self.barrier = SphereBarrier(s.radius_sum_m)
        self.obstacle = np.asarray(s.obstacle_centre_m, dtype=float)
        self.q0 = np.asarray(s.q0, dtype=float)
        self.u_des = np.asarray(s.u_des, dtype=float)
        self.filter = SafetyFilterQP(self.n, 1)
        self._hessian = np.eye(self.n)
        self._upper = np.full(self.n, s.velocity_bound)
        self._data = self.robot.model.createData()

    def kinematic_rows(self, q: np.ndarray, v: np.ndarray) -> tuple[BarrierRows, np.ndarray]:
        """Return the rows of eqs. (9)-(11) for the input q̇ and the wrist position (m)."""
        snap = self.robot.snapshot(q, v)
        rows = self.barrier.rows(snap.positions, snap.jacobians, self.obstacle)
        return rows, snap.positions[0].copy()

    def solve(self, rows: BarrierRows, gamma: float) -> FilterResult:
        """Solve min ‖u − q̇_des‖² s.t. the rows with α(h) = γh, as in eqs. (12) and (15)."""
        a, b = rows.constraint(gamma)
        return self.filter.solve(self._hessian, -self.u_des, a, b, -self._upper, self._upper)

    def joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Return the base and the joint origins 1..n and the wrist centre, (n + 2, 3) m."""
        model = self.robot.model
        pin.forwardKinematics(model, self._data, np.asarray(q, dtype=float))
        points = [np.zeros(3)] + [self._data.oMi[j].translation.copy()
                                  for j in range(1, model.njoints)]
        points.append(self.robot.frame_position(q, 'wrist_center'))
        return np.array(points)


@dataclass
class Trace:
    """One simulated run, sampled once per filter period (k = 0..N−1).

    Attributes:
        t: (N,) time, s.
        q: (N, n) joint positions, rad.
        v: (N, n) joint velocities, rad/s.
        u: (N, n) filtered command (q̇* or q̇_d*), rad/s.
        h: (N,) kinematic barrier h(q) of eq. (9), m².
        h_filtered: (N,) barrier the QP constrained (h of (9), or h_D of (14)).
        wrist: (N, 3) wrist-centre position, m.
        solve_time_s: (N,) wall time of each QP solve, s.
        statuses: (N,) filter status of each cycle.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    h: np.ndarray
    h_filtered: np.ndarray
    wrist: np.ndarray
    solve_time_s: np.ndarray
    statuses: list[FilterStatus] = field(default_factory=list)

    def summary(self, scenario: PumaScenario, gamma: float) -> dict:
        """Return the run's JSON row: gamma, min_barrier, violated and the closest approach."""
        k = int(np.argmin(self.h))
        h_min = float(self.h[k])
        fallbacks = sum(s is not FilterStatus.OPTIMAL for s in self.statuses)
        return {'gamma': float(gamma), 'min_barrier': h_min, 'violated': bool(h_min < 0.0),
                'h_min': h_min, 'd_min_m': scenario.distance_from_barrier(h_min),
                't_min_s': float(self.t[k]), 'fallback_cycles': int(fallbacks)}


def new_trace(steps: int, n: int) -> Trace:
    """Return an empty trace for ``steps`` samples of an ``n``-joint arm."""
    return Trace(t=np.zeros(steps), q=np.zeros((steps, n)), v=np.zeros((steps, n)),
                 u=np.zeros((steps, n)), h=np.zeros(steps), h_filtered=np.zeros(steps),
                 wrist=np.zeros((steps, 3)), solve_time_s=np.zeros(steps))


RowsFunction = Callable[[BarrierRows, np.ndarray, np.ndarray], BarrierRows]
"""Maps (kinematic rows, q, q̇) to the rows the QP constrains."""


def simulate_dynamic(scene: WristScene, gamma: float, rows_for_qp: RowsFunction) -> Trace:
    """Run the filter against the Euler-Lagrange arm of eq. (13) under the P velocity loop.

    Every period the QP's answer q̇_d* is handed to
    :class:`~cbf_safety.core.simulated_robot.DynamicRobot` as its velocity reference and held
    for the period (Section VI-A); the filter sees the measured q and q̇.

    Args:
        scene: The model, barrier and QP.
        gamma: γ of α(h) = γh, 1/s.
        rows_for_qp: Which rows to constrain: the kinematic ones themselves (Section VI-A)
            or the energy-based rows built on them (eq. (15)).

    Returns:
        The sampled run.
    """
    s = scene.scenario
    robot = DynamicRobot(scene.robot, scene.q0, k_vel=np.asarray(s.k_vel),
                         gravity_compensation=s.gravity_compensation, substep_s=s.period_s)
    scene.filter.reset()
    trace = new_trace(s.steps, scene.n)
    q, v = robot.q, robot.v
    for k in range(s.steps):
        kinematic, wrist = scene.kinematic_rows(q, v)
        rows = rows_for_qp(kinematic, q, v)
        result = scene.solve(rows, gamma)
        trace.t[k], trace.q[k], trace.v[k], trace.u[k] = k * s.period_s, q, v, result.u
        trace.h[k], trace.h_filtered[k], trace.wrist[k] = kinematic.h[0], rows.h[0], wrist
        trace.solve_time_s[k] = result.solve_time_s
        trace.statuses.append(result.status)
        q, v = robot.step(result.u, s.period_s)
    return trace
