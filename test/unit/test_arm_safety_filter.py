"""The eq. (18) filter on the CR-15iA-like arm: task, barrier rows, limits, escape, brake."""

from dataclasses import replace

import numpy as np
import pytest

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter, ArmSafetyFilterConfig, ObstacleSet
from cbf_safety.core.barriers import DistanceVelocityBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.core.robot_model import RobotModel
from cbf_safety.core.safety_filter import FilterStatus
from cbf_safety.experiment.closed_loop import FLANGE_DOWN, ExperimentConfig

EXPERIMENT = ExperimentConfig()
CONFIG = EXPERIMENT.filter
DT = CONFIG.period_s


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled arm with the experiment's five control points and task frame tool0."""
    return EXPERIMENT.robot()


@pytest.fixture(scope='module')
def q0(robot: RobotModel) -> np.ndarray:
    """The experiment's start pose: flange on line_start, pointing down."""
    return solve_pose(robot, EXPERIMENT.task.line_start, FLANGE_DOWN,
                      np.array(EXPERIMENT.start_guess))


def _radii(robot: RobotModel) -> np.ndarray:
    return np.array([p.radius for p in robot.control_points])


def _obstacle(position, velocity=(0.0, 0.0, 0.0)) -> ObstacleSet:
    return ObstacleSet(np.array([position], dtype=float), np.array([velocity], dtype=float),
                       np.zeros((1, 3)))


def _flange_velocity(robot: RobotModel, q: np.ndarray, twist) -> np.ndarray:
    """Joint velocity that gives the task frame the twist [v; ω] at q."""
    jac = robot.snapshot(q, np.zeros(robot.n)).task_jacobian.copy()
    return np.linalg.lstsq(jac, np.asarray(twist, dtype=float), rcond=None)[0]


def _point_accelerations(robot: RobotModel, q, v, qdd) -> np.ndarray:
    """p̈ = J q̈ + J̇q̇ of every control point (eq. (16)), (k, 3)."""
    snap = robot.snapshot(q, v)
    return np.einsum('kin,n->ki', snap.jacobians, qdd) + snap.jdot_qdot


def _pair_rows(robot: RobotModel, q, v, obstacles: ObstacleSet, config=CONFIG):
    """The eq. (17) rows of every control point against obstacle 0, built independently."""
    snap = robot.snapshot(q, v)
    k = len(robot.control_points)
    barrier = DistanceVelocityBarrier(
        config.a_max, _radii(robot) + config.obstacle_radius + config.safety_margin)
    return barrier.rows(snap.positions, np.einsum('kin,n->ki', snap.jacobians, v),
                        snap.jacobians, snap.jdot_qdot,
                        np.tile(obstacles.positions[0], (k, 1)),
                        np.tile(obstacles.velocities[0], (k, 1)),
                        np.tile(obstacles.accelerations[0], (k, 1)))


def test_without_obstacles_the_task_is_reproduced(robot, q0) -> None:
    """No obstacle: J q̈ + J̇q̇ = u_des (to the regularisation λ) when no limit binds."""
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(20):
        q = q0 + rng.uniform(-0.3, 0.3, robot.n)
        v = rng.uniform(-0.2, 0.2, robot.n)
        u_des = np.concatenate([rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.5, 0.5, 3)])
        safety = ArmSafetyFilter(robot, CONFIG, q)
        safety.reset(q, v)
        command = safety.step(q, v, ObstacleSet.empty(), u_des)
        assert command.result.status is FilterStatus.OPTIMAL
        assert np.all(np.abs(command.acceleration) < CONFIG.max_joint_acceleration)
        assert np.all(np.abs(v + command.acceleration * DT) < CONFIG.max_joint_velocity)
        snap = robot.snapshot(q, v)
        achieved = snap.task_jacobian @ command.acceleration + snap.task_jdot_qdot
        worst = max(worst, float(np.linalg.norm(achieved - u_des) / np.linalg.norm(u_des)))
        assert np.all(np.isinf(command.barrier)) and np.all(np.isinf(command.distance))
    assert worst < 0.02, f'task reproduced only to {worst:.3g} (relative)'


def test_a_far_obstacle_changes_nothing(robot, q0) -> None:
    """An obstacle 2 m away gives the same q̈ as no obstacle, with no active row."""
    v = _flange_velocity(robot, q0, [0.2, 0.1, 0.0, 0.0, 0.0, 0.0])
    u_des = np.array([1.0, -0.5, 0.3, 0.0, 0.1, 0.0])
    free = ArmSafetyFilter(robot, CONFIG, q0)
    free.reset(q0, v)
    far = ArmSafetyFilter(robot, CONFIG, q0)
    far.reset(q0, v)
    expected = free.step(q0, v, ObstacleSet.empty(), u_des)
    got = far.step(q0, v, _obstacle([-1.5, 0.5, 1.2], [0.3, 0.0, 0.0]), u_des)
    assert got.result.status is FilterStatus.OPTIMAL
    assert got.result.active_rows.size == 0
    np.testing.assert_allclose(got.acceleration, expected.acceleration, atol=1e-6)
    assert np.all(got.distance > 1.5)


def test_close_approaching_obstacle_holds_every_row_and_pushes_away(robot, q0) -> None:
    """Eq. (18): with the flange driven into an approaching obstacle, ḣ ≥ −γh holds for
    every pair to 1e-7, a row binds, and the flange accelerates away from the obstacle.
    """
    v = _flange_velocity(robot, q0, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0])  # toward +x
    obstacle = _obstacle([1.15, -0.4, 0.5], [-0.5, 0.0, 0.0])  # coming toward -x
    rows = _pair_rows(robot, q0, v, obstacle)
    assert np.all(rows.h > 0.0)  # inside the safe set, but closing at 0.8 m/s
    u_des = np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # the task pulls into the obstacle
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    safety.reset(q0, v)
    command = safety.step(q0, v, obstacle, u_des)
    assert command.result.status is FilterStatus.OPTIMAL
    a, b = rows.constraint(CONFIG.gamma)
    assert np.all(a @ command.acceleration - b >= -1e-7)
    assert command.result.active_rows.size > 0
    np.testing.assert_allclose(command.barrier, rows.h, rtol=1e-9, atol=1e-12)
    flange = [p.name for p in robot.control_points].index('flange')
    snap = robot.snapshot(q0, v)
    away = snap.positions[flange] - obstacle.positions[0]
    away /= np.linalg.norm(away)
    p_ddot = _point_accelerations(robot, q0, v, command.acceleration)
    assert away @ p_ddot[flange] > 0.5  # braking, not only "less toward"
    # Without the obstacle the same task would accelerate the flange into it.
    free = ArmSafetyFilter(robot, CONFIG, q0)
    free.reset(q0, v)
    free_acc = free.step(q0, v, ObstacleSet.empty(), u_des).acceleration
    assert away @ _point_accelerations(robot, q0, v, free_acc)[flange] < 0.0


def _check_limits(safety: ArmSafetyFilter, v_before: np.ndarray, qdd: np.ndarray) -> None:
    vmax, amax = safety.max_velocity, safety.max_acceleration
    assert np.all(np.isfinite(qdd))
    assert np.all(np.abs(qdd) <= amax + 1e-6), (qdd, amax)
    v_after = v_before + qdd * DT
    inside = np.abs(v_before) <= vmax + 1e-9
    assert np.all(np.abs(v_after[inside]) <= vmax[inside] + 1e-8)
    beyond = ~inside
    # Beyond the limit: back to it in one period if the acceleration limit allows, else the
    # strongest deceleration it allows.
    reached = np.abs(v_after[beyond]) <= vmax[beyond] + 1e-8
    strongest = np.isclose(qdd[beyond], -np.sign(v_before[beyond]) * amax[beyond], atol=1e-6)
    assert np.all(reached | strongest), (v_before, qdd)
    assert np.all(np.abs(v_after[beyond]) < np.abs(v_before[beyond]))  # it never speeds up


def test_commands_stay_within_joint_velocity_and_acceleration_limits(robot, q0) -> None:
    """Many random states, tasks and obstacles (incl. q̇ beyond q̇_max): the box always holds."""
    config = replace(CONFIG, max_joint_velocity=np.array([1.5, 1.5, 2.0, 2.5, 2.5, 3.0]),
                     max_joint_acceleration=np.array([6.0, 6.0, 8.0, 10.0, 10.0, 12.0]))
    safety = ArmSafetyFilter(robot, config, q0)
    rng = np.random.default_rng(7)
    beyond_seen = strongest_seen = 0
    for episode in range(40):
        q = q0 + rng.uniform(-0.6, 0.6, robot.n)
        v = rng.uniform(-1.3, 1.3, robot.n) * safety.max_velocity  # some beyond the limit
        safety.reset(q, v)
        beyond_seen += int(np.any(np.abs(v) > safety.max_velocity))
        for _ in range(8):
            u_des = rng.normal(0.0, 20.0, 6)
            if rng.random() < 0.6:
                centre = robot.snapshot(safety.q, safety.v).positions[rng.integers(5)]
                obstacles = _obstacle(centre + rng.uniform(-0.35, 0.35, 3),
                                      rng.uniform(-1.0, 1.0, 3))
            else:
                obstacles = ObstacleSet.empty()
            v_before = safety.v.copy()
            command = safety.step(safety.q, safety.v, obstacles, u_des)
            _check_limits(safety, v_before, command.acceleration)
            empty = np.abs(v_before) > safety.max_velocity + safety.max_acceleration * DT
            strongest_seen += int(np.count_nonzero(empty))
    assert beyond_seen > 10 and strongest_seen > 10  # the hard cases were exercised


def test_acceleration_box_beyond_the_limit_is_the_strongest_deceleration(robot, q0) -> None:
    """q̇ far beyond q̇_max (lowered at run time): the box is the point −sign(q̇)·q̈_max."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    vmax = CONFIG.max_joint_velocity
    v = np.array([1.5, -1.5, 1.0, 0.0, 0.5, -0.5]) * vmax
    safety.reset(q0, v)
    lower, upper = safety.acceleration_box()
    amax = CONFIG.max_joint_acceleration
    np.testing.assert_allclose(lower[:2], [-amax, amax])
    np.testing.assert_allclose(upper[:2], [-amax, amax])
    assert np.all(lower[2:] < upper[2:])
    np.testing.assert_allclose(upper[2], 0.0, atol=1e-12)  # exactly at the limit: no more


def test_violated_pair_relaxes_and_escapes(robot, q0) -> None:
    """h < 0 (inside the margin), at rest: the CBF row has no grip (RELAXED), the escape rows
    make every violated point accelerate away (n̂ᵀp̈ > 0), and the pair leaves the margin.
    """
    zero = np.zeros(robot.n)
    obstacle = _obstacle([0.8, -0.26, 0.5])  # 0.14 m beside the flange, 0.01 m of clearance
    rows = _pair_rows(robot, q0, zero, obstacle)
    violated = rows.h < 0.0
    assert violated.any()
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    u_des = np.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.0])  # the task pulls toward the obstacle
    command = safety.step(q0, zero, obstacle, u_des)
    assert command.result.status is FilterStatus.RELAXED
    snap = robot.snapshot(q0, zero)
    normal = snap.positions - obstacle.positions[0]
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    p_ddot = _point_accelerations(robot, q0, zero, command.acceleration)
    assert np.all(np.einsum('ki,ki->k', normal, p_ddot)[violated] > 0.0)
    # Closed on itself (planning state = command chain): the pair leaves the margin.
    for _ in range(60):
        command = safety.step(safety.q, safety.v, obstacle, u_des)
        assert np.all(np.isfinite(command.acceleration))
    assert np.min(command.barrier) >= 0.0
    assert command.result.status is FilterStatus.OPTIMAL


def test_brake_stops_within_limits_then_holds(robot, q0) -> None:
    """brake(): the strongest stop within q̈_max down to q̇ = 0, then the position holds."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    v = np.array([1.8, -1.2, 0.6, -0.3, 0.05, 0.0])
    safety.reset(q0, v)
    amax = CONFIG.max_joint_acceleration
    steps_to_stop = int(np.ceil(np.max(np.abs(v)) / (amax * DT)))
    for _ in range(steps_to_stop):
        v_before = safety.v.copy()
        command = safety.brake()
        assert command.result.status is FilterStatus.STOP
        assert np.all(np.abs(command.acceleration) <= amax + 1e-12)
        assert np.all(np.abs(command.v) <= np.abs(v_before) + 1e-12)
        assert np.all(np.isnan(command.barrier))
    np.testing.assert_allclose(safety.v, 0.0, atol=1e-12)
    held = safety.q.copy()
    for _ in range(5):
        command = safety.brake()
        np.testing.assert_array_equal(command.q, held)
        np.testing.assert_array_equal(command.v, 0.0)


def test_command_chain_integrates_position_velocity_and_acceleration(robot, q0) -> None:
    """Section VII-A: q ← q + q̇Δt + ½q̈Δt², q̇ ← q̇ + q̈Δt, for step() and brake()."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    v = _flange_velocity(robot, q0, [0.1, 0.2, 0.0, 0.0, 0.0, 0.0])
    safety.reset(q0, v)
    obstacle = _obstacle([1.2, -0.2, 0.6], [-0.3, 0.0, 0.0])
    for i in range(6):
        q_before, v_before = safety.q.copy(), safety.v.copy()
        if i < 4:
            command = safety.step(q_before, v_before, obstacle, np.array([1.0, 0, 0, 0, 0, 0]))
        else:
            command = safety.brake()
        qdd = command.acceleration
        np.testing.assert_allclose(command.q, q_before + v_before * DT + 0.5 * qdd * DT ** 2,
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(command.v, v_before + qdd * DT, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(command.q, safety.q)
        np.testing.assert_array_equal(command.v, safety.v)


def test_distance_excludes_the_margin_and_barrier_includes_it(robot, q0) -> None:
    """distance = centre distance − radii (nearest of two obstacles); h = that − margin − ḋ²/2a."""
    zero = np.zeros(robot.n)
    obstacles = ObstacleSet(np.array([[1.1, -0.4, 0.6], [0.4, -0.2, 1.3]]), np.zeros((2, 3)),
                            np.zeros((2, 3)))
    safety = ArmSafetyFilter(robot, CONFIG, q0, max_obstacles=2)
    command = safety.step(q0, zero, obstacles, np.zeros(6))
    points = robot.snapshot(q0, zero).positions.copy()
    centre = np.linalg.norm(points[:, None, :] - obstacles.positions[None], axis=2)
    expected = np.min(centre, axis=1) - _radii(robot) - CONFIG.obstacle_radius
    np.testing.assert_allclose(command.distance, expected, atol=1e-12)
    np.testing.assert_allclose(command.barrier, expected - CONFIG.safety_margin, atol=1e-12)
    # Both obstacles are the nearest for some point: the minimum really runs over obstacles.
    assert len(set(np.argmin(centre, axis=1))) == 2

    # Approaching: h loses ḋ²/(2 a_max) more, the distance does not.
    v = _flange_velocity(robot, q0, [0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    obstacle = _obstacle(obstacles.positions[0])
    command = ArmSafetyFilter(robot, CONFIG, q0).step(q0, v, obstacle, np.zeros(6))
    snap = robot.snapshot(q0, v)
    normal = snap.positions - obstacle.positions[0]
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    d_dot = np.einsum('ki,ki->k', normal, np.einsum('kin,n->ki', snap.jacobians, v))
    distance = (np.linalg.norm(snap.positions - obstacle.positions[0], axis=1)
                - _radii(robot) - CONFIG.obstacle_radius)
    np.testing.assert_allclose(command.distance, distance, atol=1e-12)
    closing = d_dot < 0.0
    assert closing[-1]
    expected_h = distance - CONFIG.safety_margin - np.where(
        closing, d_dot ** 2 / (2.0 * CONFIG.a_max), 0.0)
    np.testing.assert_allclose(command.barrier, expected_h, atol=1e-12)


def test_configure_new_gamma_changes_the_right_hand_side_and_keeps_the_state(
        robot, q0, monkeypatch) -> None:
    """configure(γ'): same rows A, b shifted by (γ − γ')h; q, q̇ and the limits untouched."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    calls = []
    solve = safety.qp.solve

    def spy(hessian, gradient, a, b, *args, **kwargs):
        calls.append((np.array(a), np.array(b)))
        return solve(hessian, gradient, a, b, *args, **kwargs)

    monkeypatch.setattr(safety.qp, 'solve', spy)
    v = _flange_velocity(robot, q0, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    obstacle = _obstacle([1.15, -0.4, 0.5], [-0.3, 0.0, 0.0])
    u_des = np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    safety.reset(q0, v)
    first = safety.step(q0, v, obstacle, u_des)
    q_state, v_state = safety.q.copy(), safety.v.copy()
    safety.configure(replace(CONFIG, gamma=1.0))
    np.testing.assert_array_equal(safety.q, q_state)
    np.testing.assert_array_equal(safety.v, v_state)
    assert safety.config.gamma == 1.0
    safety.reset(q0, v)
    second = safety.step(q0, v, obstacle, u_des)
    (a1, b1), (a2, b2) = calls
    np.testing.assert_allclose(a2, a1, atol=1e-12)
    np.testing.assert_allclose(b2 - b1, (CONFIG.gamma - 1.0) * first.barrier, atol=1e-12)
    assert not np.allclose(b2, b1)
    np.testing.assert_allclose(second.barrier, first.barrier)
    with pytest.raises(ConfigError, match='gamma'):
        replace(CONFIG, gamma=-1.0)


def test_configure_refusing_bad_limits_keeps_the_old_config(robot, q0) -> None:
    """A bad joint limit raises ConfigError and leaves γ and the limits as they were."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    with pytest.raises(ConfigError, match='max_joint_velocity'):
        safety.configure(replace(CONFIG, gamma=1.0, max_joint_velocity=-1.0))
    assert safety.config.gamma == CONFIG.gamma


@pytest.mark.parametrize('bad', ['position', 'velocity', 'acceleration', 'u_des'])
def test_non_finite_input_stops_with_a_finite_command(robot, q0, bad: str) -> None:
    """A NaN/Inf obstacle estimate or task: STOP, a finite command inside the box, no NaN state."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    v = _flange_velocity(robot, q0, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    safety.reset(q0, v)
    arrays = {'position': np.array([[1.1, -0.4, 0.5]]), 'velocity': np.zeros((1, 3)),
              'acceleration': np.zeros((1, 3))}
    u_des = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    if bad == 'u_des':
        u_des[0] = np.nan
    else:
        arrays[bad][0, 1] = np.nan if bad != 'acceleration' else np.inf
    lower, upper = safety.acceleration_box()
    command = safety.step(q0, v, ObstacleSet(arrays['position'], arrays['velocity'],
                                             arrays['acceleration']), u_des)
    assert command.result.status is FilterStatus.STOP
    assert np.all(np.isfinite(command.acceleration))
    assert np.all(np.isfinite(command.q)) and np.all(np.isfinite(command.v))
    assert np.all(command.acceleration >= lower) and np.all(command.acceleration <= upper)
    # The stop decelerates: every joint's speed drops (or stays 0).
    assert np.all(np.abs(command.v) <= np.abs(v) + 1e-12)
    # The next valid cycle is normal again.
    command = safety.step(safety.q, safety.v, _obstacle([-1.5, 0.0, 1.0]),
                          np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert command.result.status is FilterStatus.OPTIMAL


def test_bad_configuration_raises(robot, q0) -> None:
    """Bad filter parameters raise ConfigError naming the value; so does a robot without points."""
    for name, value in (('gamma', 0.0), ('a_max', -1.0), ('period_s', np.nan),
                        ('safety_margin', -0.01)):
        with pytest.raises(ConfigError, match=name):
            ArmSafetyFilterConfig(**{name: value})
    with pytest.raises(ConfigError, match='max_joint_acceleration'):
        ArmSafetyFilter(robot, replace(CONFIG, max_joint_acceleration=[1.0, 2.0, 0.0, 1, 1, 1]),
                        q0)
    bare = RobotModel(robot.urdf_path, (), 'tool0')
    with pytest.raises(ConfigError, match='control points'):
        ArmSafetyFilter(bare, CONFIG, q0)
