"""Closed-loop inverse kinematics of the task frame (used once, for the start configuration)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.robot_model import RobotModel


def solve_pose(robot: RobotModel, position: ArrayLike, rotation: ArrayLike, q_guess: ArrayLike,
               tolerance: float = 1e-8, max_iterations: int = 500, damping: float = 1e-6
               ) -> np.ndarray:
    """Joint positions that put the task frame at (position m, rotation), within limits.

    Damped least squares on the 6-D error [p − p*; log3(R* Rᵀ)] with the snapshot's task
    Jacobian, starting from ``q_guess``.

    Raises:
        ConfigError: the pose is not reached (out of reach or beyond the joint limits).
    """
    target_p = np.asarray(position, dtype=float)
    target_r = np.asarray(rotation, dtype=float)
    q = np.array(q_guess, dtype=float)
    zero = np.zeros(robot.n)
    error = np.full(6, np.inf)
    for _ in range(max_iterations):
        snap = robot.snapshot(q, zero)
        error = np.concatenate([target_p - snap.task_position,
                                pin.log3(target_r @ snap.task_rotation.T)])
        if float(np.linalg.norm(error)) < tolerance:
            break
        jac = snap.task_jacobian
        step = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), error)
        step *= min(1.0, 0.2 / max(float(np.max(np.abs(step))), 1e-12))  # ≤ 0.2 rad a step
        q = robot.clamp_to_limits(q + step)
    if float(np.linalg.norm(error)) >= 1e-6:
        raise ConfigError(f'the task frame cannot reach {target_p.tolist()} with that '
                          f'orientation (residual {np.linalg.norm(error):.3g})')
    return q
