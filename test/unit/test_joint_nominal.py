"""The joint-space nominal: JointTargetTracker's PD law and ArmSafetyFilter.step_joint.

step_joint minimises ‖q̈ − q̈_des‖² (eq. (18) with J = I) under the same eq. (17) rows and
joint limits as step: a streamed joint target is reached when the way is free, and the arm
stops short of an obstacle on the way.
"""

import numpy as np
import pytest

from cbf_safety.core import (ArmSafetyFilter, ArmSafetyFilterConfig, BadInputError, ConfigError,
                             FilterStatus, JointTargetTracker, JointTargetTrackerConfig,
                             ObstacleSet, RobotModel)
from support.arm import five_point_arm, line_start_pose

CONFIG = ArmSafetyFilterConfig()
FLANGE = 4
#: Discrete-time dip of h below 0 at Δt = 8 ms while held at a barrier (see
#: test_cell_barriers.DIP_M), m.
DIP_M = 2.5e-3


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled arm with five control points and the task frame tool0."""
    return five_point_arm()


@pytest.fixture(scope='module')
def q0(robot: RobotModel) -> np.ndarray:
    """Flange at (0.8, −0.4, 0.5), pointing down."""
    return line_start_pose(robot)


def _target(q0: np.ndarray) -> np.ndarray:
    """A joint target that swings the flange ~0.8 m along +y (base +0.9 rad, elbow moves)."""
    return q0 + np.array([0.9, 0.1, -0.15, 0.2, 0.1, -0.3])


def _run(robot, q0, target, obstacles: ObstacleSet, seconds: float):
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    tracker = JointTargetTracker.for_robot(robot)
    tracker.set_target(target)
    commands = []
    for _ in range(int(round(seconds / CONFIG.period_s))):
        v_before = safety.v.copy()
        qdd_des = tracker.acceleration(safety.q, safety.v)
        command = safety.step_joint(safety.q, safety.v, obstacles, qdd_des)
        # Within the joint limits, every cycle.
        assert np.all(np.abs(command.acceleration) <= CONFIG.max_joint_acceleration + 1e-9)
        assert np.all(np.abs(command.v) <= CONFIG.max_joint_velocity + 1e-9)
        np.testing.assert_allclose(command.v, v_before + command.acceleration * CONFIG.period_s,
                                   atol=1e-15)
        commands.append(command)
    return safety, commands


def test_without_obstacles_the_joints_converge_to_the_target_within_the_limits(
        robot, q0) -> None:
    target = _target(q0)
    safety, commands = _run(robot, q0, target, ObstacleSet.empty(), 3.0)
    np.testing.assert_allclose(safety.q, target, atol=1e-3)
    np.testing.assert_allclose(safety.v, 0.0, atol=1e-2)
    # The limits bound the motion on the way (the base joint moves 0.9 rad): some cycle
    # accelerates at q̈_max, and nothing was filtered away from the nominal otherwise.
    assert max(np.abs(c.acceleration).max() for c in commands) == pytest.approx(
        CONFIG.max_joint_acceleration)
    assert all(c.result.status is FilterStatus.OPTIMAL for c in commands)


def test_a_target_inside_an_obstacle_stops_the_joints_short(robot, q0) -> None:
    """An obstacle just past the target, so that reaching the target means contact: the
    flange stops at the obstacle's margin (h ≥ 0 up to the discrete-time dip), at rest,
    with the joints short of the target.
    """
    target = _target(q0)
    beyond = robot.snapshot(q0 + 1.1 * (target - q0), np.zeros(6)).positions[FLANGE]
    obstacle = ObstacleSet(beyond[None], np.zeros((1, 3)), np.zeros((1, 3)))
    safety, commands = _run(robot, q0, target, obstacle, 3.0)
    barrier = np.array([c.barrier for c in commands])
    assert barrier.min() >= -DIP_M, barrier.min()
    assert min(c.distance.min() for c in commands) > CONFIG.safety_margin - DIP_M
    assert abs(safety.q[0] - target[0]) > 0.05  # the base joint stopped short
    snap = robot.snapshot(safety.q, safety.v)
    assert np.linalg.norm(snap.jacobians[FLANGE] @ safety.v) < 0.03  # nearly at rest
    assert barrier[-1, FLANGE] == pytest.approx(0.0, abs=0.01)  # at the obstacle's margin


def test_a_target_behind_a_person_stops_the_joints_short(robot, q0) -> None:
    """A person (a column of obstacle points, 0 to 1.6 m high) where the flange passes
    halfway: the joints stop well short of the target behind them and no control point
    touches the person; without the person they reach it (previous tests).
    """
    target = _target(q0)
    halfway = robot.snapshot(0.5 * (q0 + target), np.zeros(6)).positions[FLANGE]
    column = np.array([[halfway[0], halfway[1], z] for z in np.arange(0.0, 1.61, 0.1)])
    person = ObstacleSet(column, np.zeros_like(column), np.zeros_like(column))
    safety, commands = _run(robot, q0, target, person, 3.0)
    distance = np.array([c.distance for c in commands])
    # No contact: every point stays outside the person (the margin is 0.05 m; h dips a few
    # mm below 0 where several points press on the column, see DIP_M).
    assert distance.min() > 0.04, distance.min()
    assert np.array([c.barrier for c in commands]).min() > -2.0 * DIP_M
    assert target[0] - safety.q[0] > 0.5  # the base joint stopped more than 0.5 rad short
    flange_y = robot.snapshot(safety.q, safety.v).positions[FLANGE, 1]
    assert flange_y < halfway[1] - 0.1  # still on the near side of the person


def test_step_joint_is_eq_18_with_j_identity(robot, q0) -> None:
    """Nothing binds: q̈* = q̈_des, with no solver call. Beyond the limits: q̈_des clipped to
    the box (the QP's answer for H = I). The chain integrates as for step().
    """
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    qdd_des = np.array([0.5, -0.3, 0.2, 0.1, -0.4, 0.6])
    command = safety.step_joint(q0, np.zeros(6), ObstacleSet.empty(), qdd_des)
    assert command.result.status is FilterStatus.OPTIMAL and command.result.solves == 0
    np.testing.assert_allclose(command.acceleration, qdd_des, rtol=0, atol=1e-15)
    dt = CONFIG.period_s
    np.testing.assert_allclose(command.q, q0 + 0.5 * qdd_des * dt * dt, atol=1e-15)
    safety.reset(q0)
    big = np.array([50.0, -50.0, 1.0, 0.0, 20.0, -3.0])
    command = safety.step_joint(q0, np.zeros(6), ObstacleSet.empty(), big)
    np.testing.assert_allclose(command.acceleration, np.clip(big, -8.0, 8.0), atol=1e-6)
    nan = safety.step_joint(q0, np.zeros(6), ObstacleSet.empty(), np.full(6, np.nan))
    assert nan.result.status is FilterStatus.STOP and np.all(np.isfinite(nan.acceleration))


def test_tracker_pd_law_hold_clear_and_limits(robot) -> None:
    config = JointTargetTrackerConfig(stiffness=np.arange(1.0, 7.0), damping=3.0)
    tracker = JointTargetTracker(6, config, position_lower=-np.ones(6),
                                 position_upper=np.ones(6))
    q, v = np.full(6, 0.1), np.full(6, 0.2)
    np.testing.assert_allclose(tracker.acceleration(q, v), -3.0 * v)  # no target: damp
    tracker.set_target(np.full(6, 0.5), velocities=np.full(6, 0.1),
                       accelerations=np.full(6, 1.0))
    expected = np.arange(1.0, 7.0) * 0.4 + 3.0 * (0.1 - 0.2) + 1.0
    np.testing.assert_allclose(tracker.acceleration(q, v), expected)
    tracker.set_target(np.array([2.0, -3.0, 0.0, 0.0, 0.0, 0.0]))  # clipped to ±1
    np.testing.assert_allclose(tracker.target[0], [1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(tracker.target[1], 0.0)
    with pytest.raises(BadInputError, match='positions must be 6 finite'):
        tracker.set_target(np.full(6, np.nan))
    with pytest.raises(BadInputError, match='velocities must be 6 finite'):
        tracker.set_target(np.zeros(6), velocities=np.zeros(5))
    np.testing.assert_allclose(tracker.target[0], [1.0, -1.0, 0.0, 0.0, 0.0, 0.0])  # kept
    tracker.clear()
    assert tracker.target is None
    np.testing.assert_allclose(tracker.acceleration(q, v), -3.0 * v)
    for_robot = JointTargetTracker.for_robot(robot)
    for_robot.set_target(robot.position_upper + 1.0)
    np.testing.assert_allclose(for_robot.target[0], robot.position_upper)


def test_bad_tracker_configs_raise_config_errors() -> None:
    for kwargs, message in (({'stiffness': 0.0}, 'stiffness'),
                            ({'damping': -1.0}, 'damping'),
                            ({'stiffness': [1.0, np.nan]}, 'stiffness'),
                            ({'damping': 'fast'}, 'damping')):
        with pytest.raises(ConfigError, match=message):
            JointTargetTrackerConfig(**kwargs)
    with pytest.raises(ConfigError, match='stiffness needs one value or 6'):
        JointTargetTracker(6, JointTargetTrackerConfig(stiffness=[1.0, 2.0]))
    with pytest.raises(ConfigError, match='position_lower must be <='):
        JointTargetTracker(2, position_lower=[1.0, 1.0], position_upper=[0.0, 2.0])
    with pytest.raises(ConfigError, match='n >= 1'):
        JointTargetTracker(0)
