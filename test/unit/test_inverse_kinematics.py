"""solve_pose: the start configuration of the experiment (task frame on a given pose)."""

import numpy as np
import pinocchio as pin
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.core.robot_model import RobotModel
from cbf_safety.experiment.closed_loop import FLANGE_DOWN, ExperimentConfig

EXPERIMENT = ExperimentConfig()


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled CR-15iA-like arm with the experiment's control points, task frame tool0."""
    return EXPERIMENT.robot()


def _pose_error(robot: RobotModel, q: np.ndarray, position, rotation) -> float:
    snap = robot.snapshot(q, np.zeros(robot.n))
    return float(np.linalg.norm(np.concatenate([
        np.asarray(position) - snap.task_position,
        pin.log3(np.asarray(rotation) @ snap.task_rotation.T)])))


def test_start_pose_of_the_experiment(robot) -> None:
    """The default start: tool0 on line_start pointing down, to 1e-6, inside the limits."""
    start = EXPERIMENT.task.line_start
    q = solve_pose(robot, start, FLANGE_DOWN, np.array(EXPERIMENT.start_guess))
    assert _pose_error(robot, q, start, FLANGE_DOWN) < 1e-6
    assert np.all(q >= robot.position_lower) and np.all(q <= robot.position_upper)
    # The same for the other end of the line, from the same guess.
    end = EXPERIMENT.task.line_end
    q_end = solve_pose(robot, end, FLANGE_DOWN, np.array(EXPERIMENT.start_guess))
    assert _pose_error(robot, q_end, end, FLANGE_DOWN) < 1e-6


def _smallest_singular_value(robot: RobotModel, q: np.ndarray) -> float:
    return float(np.linalg.svd(robot.snapshot(q, np.zeros(robot.n)).task_jacobian)[1][-1])


def test_reaches_random_reachable_poses(robot) -> None:
    """Poses made by forward kinematics are reached to 1e-6 from a guess 0.2 rad off."""
    rng = np.random.default_rng(3)
    lower = np.maximum(robot.position_lower, -2.5)
    upper = np.minimum(robot.position_upper, 2.5)
    solved = 0
    while solved < 20:
        q_true = rng.uniform(lower + 0.3, upper - 0.3)
        q_true[4] = rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 1.5)  # away from the wrist flip
        guess = q_true + rng.uniform(-0.2, 0.2, robot.n)
        if min(_smallest_singular_value(robot, q_true),
               _smallest_singular_value(robot, guess)) < 0.05:
            continue  # near-singular guesses: the test below
        snap = robot.snapshot(q_true, np.zeros(robot.n))
        position, rotation = snap.task_position.copy(), snap.task_rotation.copy()
        q = solve_pose(robot, position, rotation, guess)
        assert _pose_error(robot, q, position, rotation) < 1e-6
        assert np.all(q >= robot.position_lower) and np.all(q <= robot.position_upper)
        solved += 1


def test_reaches_a_pose_from_a_near_singular_guess(robot) -> None:
    """A reachable pose, guess 0.1 rad off but near a singularity (smallest σ of J ≈ 0.005)."""
    q_true = np.array([1.20241884, -1.16547149, 1.18293554, -0.55332713, 0.62791028, 0.7062003])
    guess = np.array([1.25445492, -1.24620625, 1.27963821, -0.46446121, 0.51539645,
                      0.83815505])
    assert _smallest_singular_value(robot, guess) < 0.01
    snap = robot.snapshot(q_true, np.zeros(robot.n))
    position, rotation = snap.task_position.copy(), snap.task_rotation.copy()
    q = solve_pose(robot, position, rotation, guess)
    assert _pose_error(robot, q, position, rotation) < 1e-6


@pytest.mark.parametrize('position', [(3.0, 0.0, 0.5), (0.0, 0.0, 4.0), (-2.0, 2.0, -1.0)])
def test_unreachable_pose_raises_config_error(robot, position) -> None:
    """Out of reach: ConfigError naming the target, not a silently wrong configuration."""
    with pytest.raises(ConfigError, match='cannot reach'):
        solve_pose(robot, position, FLANGE_DOWN, np.array(EXPERIMENT.start_guess))
